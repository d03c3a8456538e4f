"""The two starts of Algorithm 1 (solver.initial): both feasible, on the same N segments."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.solvers import sca
from pipeline.solvers.feasibility import verify
from pipeline.solvers.initial import initial_point
from pipeline.solvers.lowcomplexity import plan
from pipeline.solvers.path import discretize_path
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Result

TECHS = ("general", "matching", "no_irs")
SMALL = dataclasses.replace(Scenario(), Delta_max=10.0)


def _gains(sc, technique):
    g = link_gains(sc)
    return g.without_irs() if technique == "no_irs" else g


@pytest.mark.parametrize("technique", TECHS)
@pytest.mark.parametrize("Q", [20.0, 300.0])  # the toy plan of Algorithm 2, and a bent one
def test_low_complexity_start_is_feasible_on_the_papers_N(technique, Q):
    sc = Scenario()
    Qv = np.full(sc.K, Q)
    g = _gains(sc, technique)
    paper = initial_point(sc, technique, Qv, SolverOptions(), g)
    warm = initial_point(sc, technique, Qv, SolverOptions(initial="low_complexity"), g)
    ok, res, data = verify(sc, technique, Qv, warm.q, warm.T, warm.tau, warm.eta, g)
    assert ok, res
    assert np.all(data >= Qv)
    assert warm.T.shape == paper.T.shape  # resampled onto the same N segments
    # it hovers at Algorithm 2's transmit points q_star_k, not at the UEs
    for qs in plan(sc, Qv, SolverOptions()).q_star:
        assert np.min(np.linalg.norm(warm.q - qs, axis=1)) < 1e-9


def test_discretize_path_with_a_given_count():
    wp = [(0.0, 0.0), (30.0, 40.0), (30.0, 40.0), (100.0, 40.0)]  # legs 50, 0, 70 m
    pts, at = discretize_path(wp, Delta_max=10.0, segments=20)
    assert pts.shape[0] - 1 == 20
    np.testing.assert_array_equal(pts[at], np.asarray(wp))  # waypoints copied exactly
    assert np.diff(at).tolist() == [8, 0, 12]  # 50:70 of 20, largest remainder first
    # too few segments for Delta_max: the ceil rule (5 + 7) applies instead
    pts, _ = discretize_path(wp, Delta_max=10.0, segments=6)
    assert pts.shape[0] - 1 == 12


@pytest.mark.parametrize("technique", TECHS)
def test_sca_from_either_start_converges_to_a_close_energy(technique):
    res = {}
    for initial in ("paper", "low_complexity"):
        recs = list(
            sca.solve(SMALL, technique, np.full(SMALL.K, 200.0), SolverOptions(initial=initial))
        )
        res[initial] = recs[-1]
        assert isinstance(res[initial], Result)
        assert res[initial].feasible and res[initial].converged, res[initial].residuals
    # two local optima of a non-convex problem: close, not equal (on this instance at Q = 100
    # and 300 they differ by at most 0.17 %, measured)
    assert res["low_complexity"].energy_j == pytest.approx(res["paper"].energy_j, rel=1e-2)
