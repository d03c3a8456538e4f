"""solver.discretization = "converged" (solvers/refine.py): the path is resampled to 1.5 N
while its budget N Delta_max binds; every refined point is feasible for the original
problem, and the outcome says when the N limit stopped the refinement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.model.power import segment_lengths, trajectory_energy
from pipeline.solvers import refine, sca
from pipeline.solvers.feasibility import verify
from pipeline.solvers.initial import initial_point
from pipeline.study.outcomes import REFINED, judge_result
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

# The reduced scenario of tests/reference/study.toml (a 40 m x 40 m area, Delta_max = 2 m):
# with N_headroom = 0 the initial N = 55 caps the path at 110 m, and at Q = 120 Mbit the
# general SCA's path is 101.8 m long (> 0.9 x 110 m), so one refinement to N = 83 follows
# (measured: 102.7 m there, E_tot 1268.99 J, 12 iterates in about a second).
SMALL = dataclasses.replace(
    Scenario(),
    q_0=(0.0, 0.0),
    q_F=(40.0, 40.0),
    q_U=((10.0, 30.0), (30.0, 10.0)),
    q_I=((12.0, 33.0), (33.0, 8.0)),
    Delta_max=2.0,
)


def run(technique, Q, sc=SMALL, **opts):
    opts = {"N_headroom": 0.0, "max_iterations": 60, **opts}
    records = list(sca.solve(sc, technique, np.full(sc.K, Q), SolverOptions(**opts)))
    its = [r for r in records if isinstance(r, Iterate)]
    (res,) = [r for r in records if isinstance(r, Result)]
    return its, res


def test_budget_binds_on_a_long_path_or_a_full_segment():
    q = np.column_stack([np.linspace(0.0, 9.5, 11), np.zeros(11)])  # 10 segments of 0.95 m
    assert refine.budget_binds(q, 1.0)  # 9.5 m > 0.9 x 10 m
    assert not refine.budget_binds(q, 1.2)  # 9.5 m < 10.8 m, longest 0.95 < 1.2
    q[5:, 0] += 0.25  # segment 4 is now 1.2 m long: at Delta_max
    assert refine.budget_binds(q, 1.2)
    assert refine.next_N(328) == 492 and refine.next_N(55) == 83


@pytest.mark.parametrize("technique", ["general", "matching", "no_irs"])
def test_resample_is_feasible_for_the_original_problem(technique):
    sc = dataclasses.replace(Scenario(), Delta_max=4.0)  # the default deployment, N = 87
    gains = link_gains(sc)
    if technique == "no_irs":
        gains = gains.without_irs()
    Q = np.full(sc.K, 60.0)
    p = initial_point(sc, technique, Q, SolverOptions(), gains)
    N = p.T.size
    M = refine.next_N(N)
    r = refine.resample(sc, technique, p, M, Q, gains)
    assert r.q.shape == (M + 1, 2) and r.T.shape == (M,) and r.tau.shape == (M, sc.K)
    assert (r.eta is not None) == (technique == "matching")
    ok, res, data = verify(sc, technique, Q, r.q, r.T, r.tau, r.eta, gains=gains)
    assert ok, res
    np.testing.assert_array_equal(r.q[[0, -1]], p.q[[0, -1]])  # endpoints exactly
    # segments shrink by N / M (triangle inequality over the covered old segments)
    D = segment_lengths(r.q)
    assert D.max() <= segment_lengths(p.q).max() * N / M * (1 + 1e-12)
    # the same path: the time is spread, not changed, up to the share and data rescale
    assert r.T.sum() == pytest.approx(p.T.sum(), rel=0.02)
    E0 = trajectory_energy(p.q, p.T, p.tau, sc)
    assert trajectory_energy(r.q, r.T, r.tau, sc) == pytest.approx(E0, rel=0.02)


def test_converged_refines_while_the_budget_binds_and_then_settles():
    paper_its, paper = run("general", 120.0)
    its, res = run("general", 120.0, discretization="converged")
    # the paper's discretization stops at N = 55 with the path at 92 % of its budget
    assert paper.refinements == 0 and paper.discretization_converged is None
    assert segment_lengths(paper.q_m).sum() > refine.BUDGET_SHARE * 55 * SMALL.Delta_max
    assert {i.N for i in paper_its} == {55}
    # converged: one refinement to 83, continued from the paper's converged point
    assert res.refinements >= 1 and res.discretization_converged is True
    refined = [i for i in its if i.solver_status == REFINED]
    assert len(refined) == res.refinements
    assert [i.iteration for i in its] == list(range(len(its)))  # the timeline runs on
    first = refined[0]
    assert first.N == 83 and first.refinement == 1
    assert all(i.N == 55 and i.refinement == 0 for i in its if i.iteration < first.iteration)
    assert its[first.iteration - 1].energy_j == paper.energy_j  # same SCA up to there
    # every refined iterate meets the original problem, and the result is better and slack
    for i in its:
        ok, why, _ = verify(SMALL, "general", np.full(SMALL.K, 120.0), i.q_m, i.T_s, i.tau_s)
        assert ok, (i.iteration, why)
    assert res.feasible and res.converged and res.T_s.size == its[-1].N
    assert res.energy_j < paper.energy_j
    assert not refine.budget_binds(res.q_m, SMALL.Delta_max)
    v = judge_result(res)
    assert v.ok and f"after {res.refinements} refinement" in v.detail()


def test_the_n_limit_says_not_discretization_converged():
    its, res = run("general", 120.0, discretization="converged", N_max=60)
    assert res.refinements == 0 and res.discretization_converged is False
    assert res.feasible and res.converged
    v = judge_result(res)
    assert v.outcome == "not_discretization_converged" and not v.ok
    assert "N = 55" in v.detail()


def test_a_slack_budget_is_not_refined():
    """A low data constraint: the path (straight, 56.6 m) is far below its budget, so the
    converged discretization is the paper's, iterate for iterate."""
    paper_its, paper = run("general", 2.0, N_headroom=0.25)
    its, res = run("general", 2.0, N_headroom=0.25, discretization="converged")
    assert res.refinements == 0 and res.discretization_converged is True
    assert [i.energy_j for i in its] == [i.energy_j for i in paper_its]
