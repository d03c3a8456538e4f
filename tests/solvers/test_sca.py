"""SCA stages (Algorithm 1): general (P5), matching (P7), no IRS; judged on the original problem."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import Scenario, SolverOptions
from pipeline.model.channel import link_gains
from pipeline.model.power import max_range_speed, segment_lengths
from pipeline.solvers import problems, sca
from pipeline.solvers.initial import initial_point
from pipeline.solvers.verify import verify
from pipeline.stage import Iterate, Result

TECHS = ("general", "matching", "no_irs")
# The small instance: the default deployment with 10-m segments (N = 45 instead of 328), so
# that a whole SCA run takes a fraction of a second.
SMALL = dataclasses.replace(Scenario(), Delta_max=10.0)


def run(sc, technique, Q, **opts):
    records = list(sca.solve(sc, technique, np.full(sc.K, Q), SolverOptions(**opts)))
    its = [r for r in records if isinstance(r, Iterate)]
    (res,) = [r for r in records if isinstance(r, Result)]
    return its, res


def gains_for(sc, technique):
    g = link_gains(sc)
    return g.without_irs() if technique == "no_irs" else g


@pytest.mark.parametrize("technique", TECHS)
def test_initial_point_is_feasible(technique):
    sc = Scenario()
    Q = np.full(sc.K, 300.0)
    g = gains_for(sc, technique)
    p = initial_point(sc, technique, Q, SolverOptions(), g)
    ok, res, data = verify(sc, technique, Q, p.q, p.T, p.tau, p.eta, g)
    assert ok, res
    assert np.all(data >= Q)
    # the path visits every UE (it hovers above each)
    for qu in sc.q_U:
        assert np.min(np.linalg.norm(p.q - np.array(qu), axis=1)) < 1e-9


# Energies [J] of the small instance, obtained by running this SCA (epsilon = 1e-4) on
# 2026-12-13; their plausibility is checked independently by the tests below (straight-line
# energy at small Q, ordering at large Q).  Tolerance 1e-3 relative: the SCA stops when
# E_tot improves by less than epsilon = 1e-4 per iteration, so a change in floating-point
# summation order may stop it an iteration earlier or later, moving E by a few 1e-4.
PINNED = {
    ("general", 200.0): 3176.84,
    ("matching", 200.0): 3315.66,
    ("no_irs", 200.0): 4781.52,
}


@pytest.mark.parametrize("technique", TECHS)
def test_small_instance_pinned_monotone_verified(technique):
    its, res = run(SMALL, technique, 200.0)
    E = np.array([it.energy_j for it in its])
    assert its[0].iteration == 0 and its[0].solver_status == "initial"
    assert np.all(np.diff(E) <= 1e-6 * E[0]), "E_tot must be non-increasing over iterations"
    assert res.feasible and res.converged, (res.status, res.residuals)
    assert np.all(res.data_mbit >= 200.0 * (1 - 1e-6))
    assert res.energy_j == pytest.approx(PINNED[(technique, 200.0)], rel=1e-3)
    assert res.energy_j == pytest.approx(E[-1])


@pytest.mark.parametrize("technique", TECHS)
def test_tiny_Q_is_the_straight_line_at_V_e(technique):
    """Default scenario (N = 328, the paper's scale): at a tiny Q the optimum is the straight
    line q_0 -> q_F at V_e = argmin P(V)/V: E = 141.42 m x 8.829 J/m = 1248.6 J (docs/design.md section 2).
    The 0.05 % tolerance covers P_c tau (0.1 W x ~1 s) and the discretization."""
    sc = Scenario()
    its, res = run(sc, technique, 1e-3)
    assert res.feasible and res.converged
    L = float(np.linalg.norm(np.subtract(sc.q_F, sc.q_0)))
    assert res.energy_j == pytest.approx(1248.6, rel=5e-4)
    D = segment_lengths(res.q_m)
    assert D.sum() == pytest.approx(L, rel=1e-5)
    moving = res.T_s > 0
    V = D[moving] / res.T_s[moving]
    assert np.allclose(V[D[moving] > 1e-3], max_range_speed(sc), rtol=1e-3)


def test_large_Q_ordering_general_matching_no_irs():
    """Sec. V: the general IRS usage case is a lower bound; no IRS is the worst."""
    E = {t: run(SMALL, t, 500.0)[1].energy_j for t in TECHS}
    assert E["general"] <= E["matching"] <= E["no_irs"]
    assert E["no_irs"] > 1.3 * E["general"]


@pytest.mark.parametrize("K,W", [(1, 1), (2, 1), (1, 2)])
def test_sisu_simu_special_cases(K, W):
    """(P3) SISU and (P4) SIMU are K = 1 and/or W = 1 of the same code."""
    sc = dataclasses.replace(SMALL, q_U=Scenario().q_U[:K], q_I=Scenario().q_I[:W])
    for technique in TECHS:
        its, res = run(sc, technique, 150.0)
        assert res.feasible and res.converged, (technique, res.status)
        assert res.tau_s.shape == (res.T_s.shape[0], K)
        if technique == "matching":
            assert res.eta_s.shape == (res.T_s.shape[0], W, K)


def test_chi_margin_raises_delivered_data():
    _, res = run(SMALL, "no_irs", 100.0, chi_mbit=20.0)
    assert res.feasible
    assert np.all(res.data_mbit >= 120.0 * (1 - 1e-6))


def test_solver_failure_keeps_last_verified_iterate(monkeypatch):
    """A Clarabel failure at iteration 2 stops the loop; the result is iteration 1, verified."""
    real = problems.ConicSolver.solve
    calls = {"n": 0}

    def flaky(self, sub):
        calls["n"] += 1
        sol, status, t = real(self, sub)
        return (sol, "NumericalError", t) if calls["n"] == 2 else (sol, status, t)

    monkeypatch.setattr(problems.ConicSolver, "solve", flaky)
    its, res = run(SMALL, "no_irs", 200.0)
    assert [it.iteration for it in its] == [0, 1]
    assert res.status == "NumericalError" and not res.converged
    assert res.feasible
    assert res.energy_j == pytest.approx(its[-1].energy_j)
