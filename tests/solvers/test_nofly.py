"""The worked example of docs/design.md section 9: a circular no-fly zone added to the cvxpy
backend (solver.no_fly), judged on the returned trajectory, not on the solver's status."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import ConfigError, Scenario, SolverOptions, load_study
from pipeline.outcomes import SOLVED_STATUSES
from pipeline.solvers import sca
from pipeline.stage import Result

ZONE = (50.0, 50.0, 10.0)  # on the straight line q_0 -> q_F of the small-Q optimum [m]
# 5-m segments (N = 77): a run takes seconds, and the zone (radius 10 m) spans 4 segments
SC = dataclasses.replace(Scenario(), Delta_max=5.0)


def _min_distance_to_polyline(q, c, samples: int = 201) -> float:
    """Distance [m] from c to the flown polyline q, by sampling every segment densely (an
    independent check of solvers/verify.no_fly_margin_m, which projects exactly)."""
    s = np.linspace(0.0, 1.0, samples)[None, :, None]
    pts = q[:-1, None, :] + s * np.diff(q, axis=0)[:, None, :]
    return float(np.linalg.norm(pts - np.asarray(c), axis=2).min())


def test_trajectory_stays_outside_the_zone():
    recs = list(sca.solve(SC, "general", np.full(SC.K, 10.0),
                          SolverOptions(backend="cvxpy", no_fly=(ZONE,))))
    res = recs[-1]
    assert isinstance(res, Result) and res.feasible and res.converged, res.residuals
    x, y, r = ZONE
    # every segment outside the circle (sampling resolution 5 m / 200 = 2.5 cm; the
    # restriction's margin is r_safe - r = 0.31 m at the points, >= 0 on the chords)
    assert _min_distance_to_polyline(res.q_m, (x, y)) >= r
    assert res.residuals["no_fly_m"] <= 0.0
    # the zone is what shapes the path: it passes close to the circle, and the energy is
    # above the straight line at V_e (1248.6 J, docs/design.md section 2)
    assert _min_distance_to_polyline(res.q_m, (x, y)) < r + 1.0
    assert res.energy_j > 1248.6 * 1.001
    np.testing.assert_allclose(res.q_m[[0, -1]], [SC.q_0, SC.q_F], atol=1e-9)
    assert np.all(res.data_mbit >= 10.0 * (1 - 1e-6))


def test_without_the_zone_the_path_crosses_it():
    """The control: the same case without no_fly flies through the circle."""
    res = list(sca.solve(SC, "general", np.full(SC.K, 10.0), SolverOptions(backend="cvxpy")))[-1]
    assert _min_distance_to_polyline(res.q_m, ZONE[:2]) < 1.0


def test_the_nofly_study_loads():
    st = load_study("nofly")
    assert st.solver.backend == "cvxpy" and st.solver.no_fly == ((50.0, 50.0, 10.0),)


@pytest.mark.parametrize("overrides,word", [
    (["solver.backend=direct"], "backend"),
    (["techniques=['general', 'low_complexity']"], "low_complexity"),
    (["solver.no_fly=[[0.0, 0.0, 5.0]]"], "q_0"),
    (["solver.no_fly=[[50.0, 50.0, -1.0]]"], "radius > 0"),
    (["solver.no_fly=[[50.0, 50.0]]"], "[x, y, radius]"),
    # a centre at 1e300 m overflowed the no-fly margin (NaN): the case failed at its start
    (["solver.no_fly=[[1e300, 0.0, 1.0]]"], "within 1e+06 m"),
    (["solver.no_fly=[[50.0, 50.0, 2e6]]"], "within 1e+06 m"),
    (["solver.no_fly=" + str([[50.0, 50.0, 1.0]] * 17)], "at most 16 zones"),
])
def test_bad_no_fly_is_one_line(overrides, word):
    with pytest.raises(ConfigError) as e:
        load_study("nofly", overrides)
    assert word in str(e.value) and "\n" not in str(e.value)


# 5.3 m from q_0 = (0, 0): outside the radius 5 m, inside r_safe = sqrt(5^2 + 2.5^2) = 5.59 m
# at Delta_max = 5 m, and behind q_0, off the path of the paper's start
NEAR_Q0 = (-5.3, 0.0, 5.0)


def test_a_zone_within_r_safe_of_q0_cannot_be_solved():
    """Why config refuses it: q_0 is a fixed point of every iterate and the restriction asks
    ||q[n] - c|| >= r_safe of every point, so the first subproblem is already infeasible."""
    recs = list(sca.solve(SC, "general", np.full(SC.K, 10.0),
                          SolverOptions(backend="cvxpy", no_fly=(NEAR_Q0,))))
    assert recs[-1].iterations == 0 and recs[-1].status not in SOLVED_STATUSES


def test_a_zone_within_r_safe_of_q0_is_bad_input():
    with pytest.raises(ConfigError) as e:
        load_study("nofly", ["scenario.Delta_max=5.0", f"solver.no_fly=[{list(NEAR_Q0)}]"])
    msg = str(e.value)
    assert "solver.no_fly[0]" in msg and "scenario.q_0" in msg and "5.59 m" in msg
    assert "\n" not in msg
    # just beyond r_safe the zone is accepted
    st = load_study("nofly", ["scenario.Delta_max=5.0", "solver.no_fly=[[-5.6, 0.0, 5.0]]"])
    assert st.solver.no_fly == ((-5.6, 0.0, 5.0),)
