"""Coarse-to-fine in N (solver.coarse_to_fine, solvers/coarse.py): the merged point is
feasible for the coarse problem, the resampled one for the original problem at exactly the
problem's N, the result is an iterate at N judged like any other, and a coarse phase that
gives no start at N falls back to the initial point and says so."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.model.power import segment_lengths
from pipeline.solvers import coarse, sca
from pipeline.solvers.feasibility import verify
from pipeline.solvers.initial import Point, initial_point
from pipeline.study.outcomes import RESAMPLED, SOLVED_STATUSES, judge_result
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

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


def _straight(N, length_share):
    """A straight initial-like point of N segments using ``length_share`` of N Delta_max."""
    x = np.linspace(0.0, length_share * N * SC.Delta_max, N + 1)
    return Point(np.column_stack([x, x * 0]), np.ones(N), np.ones((N, 3)) / 3, None)


def test_the_coarse_phase_applies_with_16_coarse_segments_a_slack_budget_and_no_zones():
    opts = SolverOptions()
    assert coarse.applies(SC, _straight(64, 0.8), opts)
    assert not coarse.applies(SC, _straight(60, 0.8), opts)  # 15 coarse segments
    assert not coarse.applies(SC, _straight(64, 0.95), opts)  # the budget binds already
    assert not coarse.applies(SC, _straight(1000, 0.8), SolverOptions(coarse_to_fine=1))
    zones = SolverOptions(backend="cvxpy", no_fly=((50.0, 50.0, 10.0),))
    assert not coarse.applies(SC, _straight(1000, 0.8), zones)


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
def test_a_coarse_path_at_its_length_bounds_splits_into_segments_of_Delta_max(technique):
    """N = 97 = 4 x 24 + 1 (the last coarse segment merges one): a straight coarse path with
    every coarse segment exactly s_n Delta_max long and flown at V_max splits into 97
    segments of Delta_max each, flown at V_max, through the coarse waypoints, and the point
    is feasible for the original problem."""
    N, f, D = 97, 4, SC.Delta_max
    s = coarse.sizes(N, f)
    assert s[-1] == 1
    x = np.concatenate([[0.0], np.cumsum(s * D)])
    sc = dataclasses.replace(SC, q_0=(0.0, 0.0), q_F=(float(x[-1]), 0.0))
    q_c = np.column_stack([x, np.zeros_like(x)])
    T_c = s * D / sc.V_max
    K, W = sc.K, sc.W
    tau = np.repeat(T_c[:, None] / K, K, axis=1)
    eta = np.repeat(tau[:, None, :] / W, W, axis=1) if technique == "matching" else None
    g = gains_for(technique, sc)
    Qv = np.full(K, 0.01)
    fine = coarse.refine_to(sc, technique, Point(q_c, T_c, tau, eta), f, N, Qv, g)
    assert fine.T.size == N
    assert np.allclose(segment_lengths(fine.q), D, rtol=1e-12)
    assert np.array_equal(fine.q[np.concatenate([[0], np.cumsum(s)])], q_c)
    ok, res, _ = verify(sc, technique, Qv, fine.q, fine.T, fine.tau, fine.eta, g)
    assert ok, res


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
        ok, r, _ = verify(
            sc_c, technique, np.full(3, Q), it.q_m, it.T_s, it.tau_s, it.eta_s, gains_for(technique)
        )
        assert ok, (it.iteration, r)
    assert res.T_s.size == N and res.feasible and res.converged
    assert judge_result(res).outcome == "converged"
    plain_its, plain = run(technique, coarse_to_fine=1)
    assert all(it.coarsening == 1 for it in plain_its)
    assert abs(res.energy_j - plain.energy_j) <= 1e-3 * plain.energy_j
    at_N = sum(it.solver_status in SOLVED_STATUSES for it in its[k:])
    plain_solves = sum(it.solver_status in SOLVED_STATUSES for it in plain_its)
    assert at_N <= plain_solves / 2


def test_a_resampled_point_that_fails_verification_falls_back_to_the_initial_point(monkeypatch):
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
    # the run at N started from the initial point: its first solve is plain's first
    plain_its, plain = run("general", coarse_to_fine=1)
    assert first_at_N.energy_j == pytest.approx(plain_its[1].energy_j, rel=1e-9)
    assert first_at_N.recovery.startswith(
        f"the coarse result resampled to N = {its[0].N}: not verified (data_mbit="
    )
    assert first_at_N.recovery.endswith(", solved from the initial point")
    assert res.converged and res.feasible and res.T_s.size == its[0].N


class _Stopping:
    """A backend whose every subproblem ends NumericalError (as Clarabel may)."""

    def step(self, lin):
        from pipeline.solvers.problems import Step

        return Step({}, float("nan"), "NumericalError", 0.0, 0.0)


def _stop_when(monkeypatch, at_N: bool, after: int = 0):
    """sca's backends, with those of the run at N (at_N) or of the coarse phase stopping
    after ``after`` good solves."""
    real = sca._backend

    def backend(sc, technique, Q_eff, options):
        b = real(sc, technique, Q_eff, options)
        if (np.ndim(sc.Delta_max) == 0) != at_N:
            return b
        calls = {"n": 0}

        class Wrapped:
            def step(self, lin):
                calls["n"] += 1
                return b.step(lin) if calls["n"] <= after else _Stopping().step(lin)

        return Wrapped()

    monkeypatch.setattr(sca, "_backend", backend)


def test_a_fallback_whose_run_at_N_stops_at_once_is_the_initial_point(monkeypatch):
    """The result after a fallback whose first solve at N stops is the initial point, and
    it says so: iteration 0 (not the number of the last coarse iterate), N segments, the
    solver stop and the coarse phase named in the status."""
    real = coarse.refine_to

    def short(*a, **k):
        p = real(*a, **k)
        return Point(p.q, p.T, 0.5 * p.tau, None)  # misses the data: not verified

    monkeypatch.setattr(coarse, "refine_to", short)
    _stop_when(monkeypatch, at_N=True)
    its, res = run("general")
    assert res.iterations == 0 and res.T_s.size == its[0].N
    assert res.energy_j == its[0].energy_j
    assert res.status.startswith(
        "NumericalError; before it, the coarse result resampled to "
        f"N = {its[0].N}: not verified (data_mbit="
    )
    assert judge_result(res).outcome == "solver_stopped"
    assert "at iteration 0" in judge_result(res).detail()


def test_a_coarse_phase_that_stops_midway_is_named_in_the_resampled_iterate(monkeypatch):
    """Two coarse solves, then a solver stop: the last verified coarse iterate is still a
    start at N, and the resampled iterate's recovery says how the coarse phase ended."""
    _stop_when(monkeypatch, at_N=False, after=2)
    its, res = run("no_irs")
    k = [it.solver_status for it in its].index(RESAMPLED)
    assert sum(it.solver_status in SOLVED_STATUSES for it in its[1:k]) == 2
    assert its[k].recovery.startswith("the coarse phase ended without converging (NumericalError")
    assert res.converged and res.feasible and res.T_s.size == its[0].N


def test_no_fly_zones_and_a_binding_budget_run_at_N_only():
    """With solver.no_fly (its r_safe would grow with the coarse segments) every iterate is
    at N; with N_headroom = 0 the paper's initial path (Delta_max = 1 m, N = 264) uses its
    whole budget N Delta_max, so the coarse phase does not apply, where it does at the
    default N_headroom = 0.25 (N = 328)."""
    its, res = run("general", backend="cvxpy", no_fly=((60.0, 40.0, 5.0),), max_iterations=3)
    assert all(it.coarsening == 1 and it.N == its[0].N for it in its)
    sc = Scenario()
    for headroom, applies in ((0.0, False), (0.25, True)):
        opts = SolverOptions(N_headroom=headroom)
        p = initial_point(sc, "general", np.full(3, 300.0), opts, link_gains(sc))
        assert coarse.applies(sc, p, opts) == applies, headroom


def test_a_failed_first_solve_from_the_resampled_point_restarts_from_the_initial_point(monkeypatch):
    """The first subproblem at N, linearized at the resampled coarse result, stops: the run
    at N starts again from the initial point (as with coarse_to_fine = 1) and converges, and
    its first iterate's recovery names the failed solve."""
    real = sca._backend
    calls = {"at_N": 0}

    def backend(sc, technique, Q_eff, options):
        b = real(sc, technique, Q_eff, options)
        if np.ndim(sc.Delta_max) != 0:
            return b

        class FirstFails:
            def step(self, lin):
                calls["at_N"] += 1
                return _Stopping().step(lin) if calls["at_N"] == 1 else b.step(lin)

        return FirstFails()

    monkeypatch.setattr(sca, "_backend", backend)
    its, res = run("general")
    k = [it.solver_status for it in its].index(RESAMPLED)
    assert its[k + 1].recovery == (
        f"NumericalError from the resampled iterate {k}, solved again from the initial point"
    )
    plain_its, plain = run("general", coarse_to_fine=1)
    assert its[k + 1].energy_j == pytest.approx(plain_its[1].energy_j, rel=1e-9)
    assert res.converged and res.feasible and res.T_s.size == its[0].N
