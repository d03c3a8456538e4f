"""SCA stages (Algorithm 1): general (P5), matching (P7), no IRS; judged on the original problem."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.model.power import max_range_speed, segment_lengths
from pipeline.solvers import problems, sca
from pipeline.solvers.feasibility import verify
from pipeline.solvers.initial import initial_point
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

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
    line q_0 -> q_F at V_e = argmin P(V)/V: E = 141.42 m x 8.829 J/m = 1248.6 J (docs/design.md
    section 2).  The 0.05 % tolerance covers P_c tau (0.1 W x ~1 s) and the discretization."""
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
    """A Clarabel failure at iteration 2 that the recovery cannot mend stops the loop; the
    result is iteration 1, verified, and the status says that recovery was tried."""
    real = problems.ConicSolver.solve
    calls = {"n": 0}

    def flaky(self, sub):
        calls["n"] += 1
        out = real(self, sub)
        if calls["n"] == 2:
            return dataclasses.replace(
                out, x=None, status="NumericalError", recovery="fresh solver"
            )
        return out

    monkeypatch.setattr(problems.ConicSolver, "solve", flaky)
    its, res = run(SMALL, "no_irs", 200.0, acceleration="none")
    assert [it.iteration for it in its] == [0, 1]
    assert res.status == "NumericalError; recovery tried: fresh solver" and not res.converged
    assert res.feasible
    assert res.energy_j == pytest.approx(its[-1].energy_j)
    from pipeline.study.outcomes import SOLVER_STOPPED, judge

    assert judge(res.feasible, res.converged, res.status, res.iterations).outcome == SOLVER_STOPPED


def test_recovery_ladder_solves_what_an_updated_solver_does_not(monkeypatch):
    """ConicSolver retries a solve that is not Solved with a fresh solver, then with the
    objective rescaled; the kept attempt and the steps taken are reported."""
    sc = SMALL
    g = gains_for(sc, "matching")
    Q = np.full(sc.K, 100.0)
    st = sca.tighten(sc, "matching", g, initial_point(sc, "matching", Q, SolverOptions(), g))
    sub = problems.build(sc, "matching", Q, st.lin)
    conic = problems.ConicSolver()
    first = conic.solve(sub)
    assert first.status == "Solved" and first.recovery == "" and first.ipm_iterations > 0
    # an updated solver that stalls (max_iter 1) needs the fresh one
    conic._solver.update(q=sub.c)
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose, settings.max_iter = False, 1
    conic._solver = clarabel.DefaultSolver(sub.P, sub.c, sub.A, sub.b, sub.cones, settings)
    again = conic.solve(sub)
    assert again.status == "Solved" and again.recovery == "fresh solver"
    assert again.objective_j == pytest.approx(first.objective_j, rel=1e-7)
    # every attempt fails to be Solved: all three are tried, the best is kept and named
    hard = problems.ConicSolver()
    hard.settings.max_iter = 1
    out = hard.solve(sub)
    assert out.status == "MaxIterations" and out.x is None
    assert out.recovery == "rescaled objective, max_iter 2"
    assert out.ipm_iterations == 1 + 2


def test_extrapolated_point_that_fails_is_solved_again_from_the_exact_iterate(monkeypatch):
    """A subproblem linearized at an extrapolated point that Clarabel cannot solve is solved
    again from the last exact iterate; the run still converges and says so."""
    real = problems.ConicSolver.solve
    state = {"failed": False}

    def fail_once_after_extrapolation(self, sub):
        out = real(self, sub)
        if state.get("armed") and not state["failed"]:
            state["failed"] = True
            return dataclasses.replace(out, x=None, status="InsufficientProgress")
        return out

    from pipeline.solvers import extrapolate

    real_x = extrapolate.extrapolate

    def arm(*a, **k):
        point, beta = real_x(*a, **k)
        if point is not None:
            state["armed"] = True
        return point, beta

    monkeypatch.setattr(problems.ConicSolver, "solve", fail_once_after_extrapolation)
    monkeypatch.setattr(extrapolate, "extrapolate", arm)
    its, res = run(SMALL, "no_irs", 200.0)
    assert state["failed"]
    assert res.converged and res.feasible
    recovered = [it for it in its if it.recovery]
    assert len(recovered) == 1 and "solved again from iterate" in recovered[0].recovery
    # after the failure no point is extrapolated any more
    after = [it.solver_status for it in its if it.iteration > recovered[0].iteration]
    assert "extrapolated" not in after


@pytest.mark.parametrize("technique", TECHS)
def test_extrapolation_keeps_every_iterate_verified_and_stops_on_exact_solves(technique):
    """Every iterate, extrapolated ones included, meets the original problem; energies fall
    monotonically; the last two iterates are exact solves with a decrease below epsilon; and
    the energy is no higher than plain Algorithm 1's (measured: lower by up to 0.4 % at the
    paper's N) beyond the SCA's stopping noise epsilon."""
    sc = SMALL
    its, res = run(sc, technique, 200.0)
    plain_its, plain = run(sc, technique, 200.0, acceleration="none")
    assert any(it.solver_status == "extrapolated" for it in its)
    for it in its:
        ok, r, _ = verify(sc, technique, np.full(sc.K, 200.0), it.q_m, it.T_s, it.tau_s, it.eta_s)
        assert ok, (it.iteration, r)
    E = np.array([it.energy_j for it in its])
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert its[-1].solver_status == "Solved" and its[-2].solver_status == "Solved"
    assert (E[-2] - E[-1]) / E[-2] < SolverOptions().epsilon
    assert res.converged and res.energy_j <= plain.energy_j * (1 + SolverOptions().epsilon)
    exact = sum(it.solver_status == "Solved" for it in its)
    assert exact <= sum(it.solver_status == "Solved" for it in plain_its)


def test_a_failure_after_extrapolation_at_the_last_solve_is_not_counted(monkeypatch):
    """The solve from an extrapolated point that fails does not count against
    max_iterations: it is solved again from the exact iterate, the run ends at its iteration
    limit (not_converged, not solver_stopped), and the result's number is its own iterate's."""
    from pipeline.solvers import extrapolate
    from pipeline.study.outcomes import NOT_CONVERGED, judge

    real = problems.ConicSolver.solve
    real_x = extrapolate.extrapolate
    state = {"extrapolations": 0, "armed": False}

    def arm(*a, **k):
        point, beta = real_x(*a, **k)
        if point is not None:
            state["extrapolations"] += 1
            state["armed"] = state["extrapolations"] == 2  # fail after the second one
        return point, beta

    def fail_when_armed(self, sub):
        out = real(self, sub)
        if state["armed"]:
            state["armed"] = False
            return dataclasses.replace(out, x=None, status="InsufficientProgress", ipm_iterations=7)
        return out

    monkeypatch.setattr(problems.ConicSolver, "solve", fail_when_armed)
    monkeypatch.setattr(extrapolate, "extrapolate", arm)
    its, res = run(SMALL, "no_irs", 200.0, max_iterations=3)
    exact = [it for it in its if it.solver_status == "Solved"]
    assert len(exact) == 3  # three exact solves, the failed one not among them
    assert its[-1].solver_status == "Solved" and res.iterations == its[-1].iteration
    recovered = [it for it in its if it.recovery]
    assert len(recovered) == 1 and recovered[0].recovery.startswith(
        "InsufficientProgress from the extrapolated iterate"
    )
    assert recovered[0].ipm_iterations > 7  # the failed solve's iterations are counted
    assert judge(res.feasible, res.converged, res.status, res.iterations).outcome == NOT_CONVERGED


def test_extrapolated_points_respect_the_no_fly_restriction():
    """With a no-fly zone (cvxpy backend), every extrapolated point keeps each waypoint at
    least r_safe from the centre, where the next subproblem's restriction must hold."""
    from pipeline.model.nofly import no_fly_safe_radius

    zone = (50.0, 50.0, 10.0)
    its, res = run(SMALL, "general", 100.0, backend="cvxpy", no_fly=(zone,))
    r_safe = no_fly_safe_radius(zone[2], SMALL.Delta_max)
    assert any(it.solver_status == "extrapolated" for it in its)
    for it in its:
        if it.solver_status == "extrapolated":
            d = np.linalg.norm(it.q_m - np.array(zone[:2]), axis=1)
            assert d.min() >= r_safe, it.iteration
    assert res.converged and res.feasible


def test_a_stop_after_falling_back_names_the_exact_iterate_it_returns(monkeypatch):
    """When the solve from an extrapolated point fails and the solve again from the last
    exact iterate fails too, the result is that exact iterate: Result.iterations names it,
    not the extrapolated one, and the status says both what failed and what was tried."""
    from pipeline.solvers import extrapolate

    real = problems.ConicSolver.solve
    real_x = extrapolate.extrapolate
    state = {"armed": False, "failing": False}

    def arm(*a, **k):
        point, beta = real_x(*a, **k)
        if point is not None:
            state["armed"] = True
        return point, beta

    def fail_from_then_on(self, sub):
        out = real(self, sub)
        if state["armed"]:
            state["failing"] = True
        if state["failing"]:
            return dataclasses.replace(out, x=None, status="NumericalError")
        return out

    monkeypatch.setattr(problems.ConicSolver, "solve", fail_from_then_on)
    monkeypatch.setattr(extrapolate, "extrapolate", arm)
    its, res = run(SMALL, "no_irs", 200.0)
    assert its[-1].solver_status == "extrapolated"
    (exact,) = [it for it in its if it.iteration == res.iterations]
    assert exact.solver_status == "Solved" and res.energy_j == exact.energy_j
    assert res.status == (
        f"NumericalError; recovery tried: NumericalError from the "
        f"extrapolated iterate {its[-1].iteration}, solved again from "
        f"iterate {exact.iteration}"
    )


def test_a_point_short_of_Q_by_the_solvers_tolerance_is_restored_not_stopped(monkeypatch):
    """Every solved subproblem's point with tau scaled to deliver exactly (1 - 3e-6) Q misses
    Q beyond verification's RTOL = 1e-6 but within sca.DATA_REPAIR_RTOL: the times are
    raised, the iterate verifies and says so, and the SCA converges; a point short by 1e-3
    of Q still stops the run."""
    from pipeline.model.rate import delivered_mbit
    from pipeline.solvers.initial import Point

    real = sca._point_from
    Q = 200.0

    def short_by(share):
        def point_from(values, matching, sc):
            p = real(values, matching, sc)
            data = delivered_mbit(sc, "general", p.q, p.tau, None, gains_for(sc, "general"))
            return Point(p.q, p.T, p.tau * (Q * (1 - share) / data), None)

        return point_from

    monkeypatch.setattr(sca, "_point_from", short_by(3e-6))
    its, res = run(SMALL, "general", Q)
    assert res.converged and res.feasible
    assert any(it.recovery.startswith("data short by ") for it in its)
    monkeypatch.setattr(sca, "_point_from", short_by(1e-3))
    its, res = run(SMALL, "general", Q)
    assert not res.converged and "but not verified (data_mbit=" in res.status
