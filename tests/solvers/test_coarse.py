"""Coarse-to-fine in N (solver.coarse_to_fine, solvers/coarse.py): the merged point is
feasible for the coarse problem, the resampled one for the original problem at exactly the
problem's N, the result is an iterate at N judged like any other, and a coarse phase that
gives no start at N falls back to the initial point and says so."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import Scenario, SolverOptions
from pipeline.model.channel import link_gains
from pipeline.model.power import segment_lengths
from pipeline.outcomes import RESAMPLED, SOLVED_STATUSES, judge_result
from pipeline.solvers import coarse, sca
from pipeline.solvers.initial import Point, initial_point
from pipeline.solvers.verify import verify
from pipeline.stage import Iterate, Result

TECHS = ("general", "matching", "no_irs")
# The default deployment with 4-m segments: N = 92, so the default coarse_to_fine = 4 gives
# 23 coarse segments (>= coarse.MIN_SEGMENTS); a whole case takes about a second.
SC = dataclasses.replace(Scenario(), Delta_max=4.0)
Q = 200.0


def run(technique, sc=SC, **opts):
    records = list(sca.solve(sc, technique, np.full(sc.K, Q), SolverOptions(**opts)))
    its = [r for r in records if isinstance(r, Iterate)]
    (res,) = [r for r in records if isinstance(r, Result)]
    return its, res


def gains_for(technique, sc=SC):
    g = link_gains(sc)
    return g.without_irs() if technique == "no_irs" else g


def test_sizes_cover_N_with_f_each_and_the_rest_last():
    assert list(coarse.sizes(10, 4)) == [4, 4, 2]
    assert list(coarse.sizes(12, 4)) == [4, 4, 4]
    assert list(coarse.sizes(13, 4)) == [4, 4, 4, 1]
    assert coarse.applies(64, SolverOptions()) and not coarse.applies(60, SolverOptions())
    assert not coarse.applies(1000, SolverOptions(coarse_to_fine=1))


@pytest.mark.parametrize("technique", TECHS)
def test_coarsened_and_resampled_points_are_feasible(technique):
    """N = 91 (not a multiple of 4): the merged point meets the coarse problem (per-segment
    Delta_max_n = s_n Delta_max, data at the coarse waypoints' rates), and refine_to brings a
    coarse point back to exactly N segments that meet the original problem."""
    sc = SC
    g = gains_for(technique)
    Qv = np.full(sc.K, Q)
    p = initial_point(sc, technique, Qv, SolverOptions(N_headroom=0.24), g)
    N = p.T.size
    assert N % 4 != 0
    sc_c, p_c = coarse.coarsen(sc, technique, p, 4, Qv, g)
    assert p_c.T.size == -(-N // 4)
    assert np.array_equal(sc_c.Delta_max, coarse.sizes(N, 4) * sc.Delta_max)
    ok, res, _ = verify(sc_c, technique, Qv, p_c.q, p_c.T, p_c.tau, p_c.eta, g)
    assert ok, res
    # its coarse segments are longer than the problem's Delta_max: not a plan of (P1)
    assert segment_lengths(p_c.q).max() > 1.5 * sc.Delta_max
    fine = coarse.refine_to(sc, technique, p_c, 4, N, Qv, g)
    assert fine.T.size == N
    ok, res, data = verify(sc, technique, Qv, fine.q, fine.T, fine.tau, fine.eta, g)
    assert ok, res
    assert np.all(data >= Qv)


@pytest.mark.parametrize("technique", TECHS)
def test_coarse_phase_then_the_problem_at_N(technique):
    """The iterates: the initial point at N, coarse solves at N / 4 (coarsening 4, each
    verified against the coarse problem), one resampled point at N, then solves at N; the
    result is at N, converged and feasible for the original problem, with an energy within
    1e-3 of plain Algorithm 1 at N (both stop when E_tot falls by less than epsilon = 1e-4
    per iteration, so each may stop a few 1e-4 early; measured on this instance: +2e-5
    general, +1.8e-4 matching, +3.3e-4 no IRS).  The coarse phase leaves at most half the
    solves at N that plain Algorithm 1 needs (measured: 3-5 against 18-26)."""
    its, res = run(technique)
    N = its[0].N
    status = [it.solver_status for it in its]
    k = status.index(RESAMPLED)
    assert status.count(RESAMPLED) == 1
    assert all(it.coarsening == 4 and it.N == -(-N // 4) for it in its[1:k])
    assert all(it.coarsening == 1 and it.N == N for it in its[k:])
    assert sum(it.solver_status in SOLVED_STATUSES for it in its[1:k]) >= 2
    sc_c = dataclasses.replace(SC, Delta_max=coarse.sizes(N, 4) * SC.Delta_max)
    for it in its[1:k]:
        ok, r, _ = verify(sc_c, technique, np.full(3, Q), it.q_m, it.T_s, it.tau_s, it.eta_s,
                          gains_for(technique))
        assert ok, (it.iteration, r)
    assert res.T_s.size == N and res.feasible and res.converged
    assert judge_result(res).outcome == "converged"
    plain_its, plain = run(technique, coarse_to_fine=1)
    assert all(it.coarsening == 1 for it in plain_its)
    assert abs(res.energy_j - plain.energy_j) <= 1e-3 * plain.energy_j
    at_N = sum(it.solver_status in SOLVED_STATUSES for it in its[k:])
    plain_solves = sum(it.solver_status in SOLVED_STATUSES for it in plain_its)
    assert at_N <= plain_solves / 2


def test_a_resampled_point_that_fails_verification_falls_back_to_the_initial_point(
        monkeypatch):
    """A coarse result that does not verify at N is not used: the SCA at N starts from the
    initial point, and its first iterate's recovery says what happened."""
    real = coarse.refine_to

    def short(*a, **k):
        p = real(*a, **k)
        return Point(p.q, p.T, 0.5 * p.tau, None if p.eta is None else 0.5 * p.eta)

    monkeypatch.setattr(coarse, "refine_to", short)
    its, res = run("general")
    assert RESAMPLED not in [it.solver_status for it in its]
    first_at_N = next(it for it in its if it.coarsening == 1 and it.iteration > 0)
    assert first_at_N.recovery.startswith(
        f"the coarse result resampled to N = {its[0].N}: not verified (data_mbit=")
    assert first_at_N.recovery.endswith(", solved from the initial point")
    assert res.converged and res.feasible and res.T_s.size == its[0].N
