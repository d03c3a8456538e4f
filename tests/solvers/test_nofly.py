"""The worked example of docs/design.md section 9: a circular no-fly zone added to the cvxpy
backend (solver.no_fly), judged on the returned trajectory, not on the solver's status."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.solvers import sca
from pipeline.study.load import load_study
from pipeline.study.schema import ConfigError, Scenario, SolverOptions
from pipeline.study.stage import Result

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
    recs = list(
        sca.solve(
            SC, "general", np.full(SC.K, 10.0), SolverOptions(backend="cvxpy", no_fly=(ZONE,))
        )
    )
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


@pytest.mark.parametrize(
    "overrides,word",
    [
        (["solver.backend=direct"], "backend"),
        (["techniques=['general', 'low_complexity']"], "low_complexity"),
        (["solver.no_fly=[[0.0, 0.0, 5.0]]"], "q_0"),
        (["solver.no_fly=[[50.0, 50.0, -1.0]]"], "radius > 0"),
        (["solver.no_fly=[[50.0, 50.0]]"], "[x, y, radius]"),
        # a centre at 1e300 m overflowed the no-fly margin (NaN): the case failed at its start
        (["solver.no_fly=[[1e300, 0.0, 1.0]]"], "within 1e+06 m"),
        (["solver.no_fly=[[50.0, 50.0, 2e6]]"], "within 1e+06 m"),
        (["solver.no_fly=" + str([[50.0, 50.0, 1.0]] * 17)], "at most 16 zones"),
    ],
)
def test_bad_no_fly_is_one_line(overrides, word):
    with pytest.raises(ConfigError) as e:
        load_study("nofly", overrides)
    assert word in str(e.value) and "\n" not in str(e.value)


# 5.3 m from q_0 = (0, 0): outside the radius 5 m, inside r_safe = sqrt(5^2 + 2.5^2) = 5.59 m
# at Delta_max = 5 m, and behind q_0, off the path of the paper's start
NEAR_Q0 = (-5.3, 0.0, 5.0)


def test_a_zone_within_r_safe_of_q0_cannot_be_solved():
    """Why config refuses it: q_0 is a fixed point of every iterate and the restriction asks
    ||q[n] - c|| >= r_safe of every point, so no start meets it: the start's detours around
    the zone (solvers/detour.py) never leave it."""
    from pipeline.solvers.detour import NoRoute

    with pytest.raises(NoRoute):
        list(
            sca.solve(
                SC,
                "general",
                np.full(SC.K, 10.0),
                SolverOptions(backend="cvxpy", no_fly=(NEAR_Q0,)),
            )
        )


def test_a_zone_within_r_safe_of_q0_is_bad_input():
    with pytest.raises(ConfigError) as e:
        load_study("nofly", ["scenario.Delta_max=5.0", f"solver.no_fly=[{list(NEAR_Q0)}]"])
    msg = str(e.value)
    assert "solver.no_fly[0]" in msg and "scenario.q_0" in msg and "5.59 m" in msg
    assert "\n" not in msg
    # just beyond r_safe the zone is accepted
    st = load_study("nofly", ["scenario.Delta_max=5.0", "solver.no_fly=[[-5.6, 0.0, 5.0]]"])
    assert st.solver.no_fly == ((-5.6, 0.0, 5.0),)


# ------------------------------------------------- starts and resampled points around zones


def _far_enough(q, zones, Delta_max):
    """Every waypoint at least r_safe (to rounding) from every centre [bool]."""
    from pipeline.model.nofly import no_fly_safe_radius

    q = np.asarray(q, float)
    return all(
        np.linalg.norm(q - (x, y), axis=1).min() >= no_fly_safe_radius(r, Delta_max) * (1 - 1e-12)
        for x, y, r in zones
    )


def test_route_goes_around_every_zone_and_keeps_the_waypoints():
    from pipeline.solvers import detour

    zones = ((50.0, 50.0, 10.0), (62.0, 40.0, 6.0))  # overlapping r_safe circles
    wp = np.array([[0.0, 0.0], [40.0, 20.0], [100.0, 100.0]])
    path, rows = detour.route(wp, zones, 5.0)
    np.testing.assert_array_equal(path[rows], wp)  # the stops, exactly, in order
    # densely sampled, the polyline itself keeps r_safe (not only its corners)
    s = np.linspace(0.0, 1.0, 401)[None, :, None]
    dense = (path[:-1, None, :] + s * np.diff(path, axis=0)[:, None, :]).reshape(-1, 2)
    assert _far_enough(dense, zones, 5.0)
    # the straight legs did cross: the routed path is longer, by at most the half circles
    straight = np.linalg.norm(np.diff(wp, axis=0), axis=1).sum()
    routed = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert straight < routed < straight + np.pi * (11.2 + 6.6)


@pytest.mark.parametrize("technique", ["general", "matching", "no_irs"])
@pytest.mark.parametrize("initial", ["paper", "low_complexity"])
def test_a_zone_over_a_ue_and_one_on_the_start_are_flown_around(technique, initial):
    """Before: the start hovered above the UE inside the zone, or flew through a zone on its
    leg, and every case failed at iteration 0 ("the initial point misses a constraint:
    no_fly_m")."""
    ue1, ue2 = SC.q_U[0], SC.q_U[1]
    on_leg = ((ue1[0] + ue2[0]) / 2, (ue1[1] + ue2[1]) / 2, 6.0)  # between two UEs
    zones = ((ue1[0], ue1[1], 6.0), on_leg)
    K = len(SC.q_U)
    recs = list(
        sca.solve(
            SC,
            technique,
            np.full(K, 10.0),
            SolverOptions(backend="cvxpy", no_fly=zones, initial=initial),
        )
    )
    start, res = recs[0], recs[-1]
    assert _far_enough(start.q_m, zones, SC.Delta_max)
    assert isinstance(res, Result) and res.feasible and res.converged, res.residuals
    for x, y, r in zones:
        assert _min_distance_to_polyline(res.q_m, (x, y)) >= r
    assert np.all(res.data_mbit >= 10.0 * (1 - 1e-6))


RING = [
    [round(20.0 * float(np.cos(a)), 6), round(20.0 * float(np.sin(a)), 6), 10.0]
    for a in np.arange(8) * np.pi / 4
]


def test_zones_that_enclose_q0_are_bad_input_and_nothing_is_written(tmp_path, capsys):
    """Eight overlapping zones around q_0 = (0, 0), each outside its r_safe: no start can
    leave.  Before: accepted, and every case failed at iteration 0 with files written."""
    from pipeline.cli import main

    out = tmp_path / "out"
    assert (
        main(
            ["run", "nofly", "--out", str(out), "--rerun", "off", "--set", f"solver.no_fly={RING}"]
        )
        == 2
    )
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "solver.no_fly" in err[0], err
    assert "reaches or leaves q_0 [0.0, 0.0]: the zones enclose it" in err[0]
    assert not out.exists()


def test_the_error_names_the_enclosed_point_not_the_start_of_its_leg():
    """A ring of zones around UE 1: the route cannot reach it; the error names UE 1 (it
    named the leg's start, q_0, before a reviewer's report)."""
    from pipeline.solvers import detour
    from pipeline.solvers.initial import check_start

    ue = SC.q_U[0]
    ring = tuple(
        (ue[0] + 20.0 * np.cos(a), ue[1] + 20.0 * np.sin(a), 10.0) for a in np.arange(8) * np.pi / 4
    )
    with pytest.raises(detour.NoRoute, match=r"reaches or leaves UE 1 \["):
        check_start(SC, np.full(SC.K, 10.0), SolverOptions(backend="cvxpy", no_fly=ring))


def test_a_point_on_the_r_safe_circle_is_outside_as_config_says():
    """config.check_no_fly accepts q_0 at r_safe; the start had asked r_safe (1 + 1e-6) and
    refused such a single zone ("zones that overlap enclose q_0")."""
    from pipeline.model.nofly import no_fly_safe_radius
    from pipeline.solvers import detour

    r_safe = no_fly_safe_radius(5.0, SC.Delta_max)
    zone = (-r_safe * (1 + 1e-12), 0.0, 5.0)  # q_0 = (0, 0) just outside r_safe
    load_study("nofly", ["scenario.Delta_max=5.0", f"solver.no_fly=[{list(zone)}]"])
    path, rows = detour.route(np.array([SC.q_0, SC.q_F]), (zone,), SC.Delta_max)
    np.testing.assert_array_equal(path[rows], [SC.q_0, SC.q_F])


def test_a_ue_covered_by_two_overlapping_zones_hovers_where_the_circles_cross():
    """UE at (10, 70) inside zones centred at (10, 70) and (17, 70): pushed radially out of
    one it lands in the other, and the push went back and forth until it gave up; the
    nearest point outside both is where their circles cross."""
    from pipeline.model.nofly import no_fly_safe_radius
    from pipeline.solvers import detour

    zones = ((10.0, 70.0, 5.0), (17.0, 70.0, 5.0))
    q = detour.push_out(np.array([[10.0, 70.0], [0.0, 0.0]]), zones, SC.Delta_max)
    np.testing.assert_array_equal(q[1], [0.0, 0.0])  # outside: not moved
    r_safe = no_fly_safe_radius(5.0, SC.Delta_max)
    for x, y, _ in zones:
        assert np.hypot(*(q[0] - (x, y))) >= r_safe
    assert q[0][0] == pytest.approx(13.5, abs=1e-3)  # on the bisector of the two centres
    assert abs(q[0][1] - 70.0) < r_safe  # the nearer crossing, not a far radial point
    # and the case runs from there
    sc = dataclasses.replace(SC, q_U=((10.0, 70.0), (70.0, 10.0)))
    res = list(
        sca.solve(sc, "general", np.full(2, 10.0), SolverOptions(backend="cvxpy", no_fly=zones))
    )[-1]
    assert res.feasible and res.converged, res.residuals


def test_resampled_waypoints_keep_r_safe_around_a_zone():
    """The converged discretization resamples the path (solvers/refine.py); new waypoints on
    the chords of a path that hugs a zone fall inside r_safe, where the next subproblem's
    restriction fails at its own linearization point, and new chords can cut a corner into
    the zone.  Before: refine.resample ignored the zones (the control below)."""
    from pipeline.model.channel import link_gains
    from pipeline.model.nofly import no_fly_safe_radius
    from pipeline.solvers import refine
    from pipeline.solvers.feasibility import verify
    from pipeline.solvers.initial import Point

    Q = np.full(SC.K, 10.0)
    res = list(sca.solve(SC, "general", Q, SolverOptions(backend="cvxpy", no_fly=(ZONE,))))[-1]
    p = Point(res.q_m, res.T_s, res.tau_s, None)
    gains = link_gains(SC)
    M = refine.next_N(p.T.size)
    r_safe = no_fly_safe_radius(ZONE[2], SC.Delta_max)
    nearest = lambda q: np.linalg.norm(q - ZONE[:2], axis=1).min()  # noqa: E731
    assert nearest(p.q) < r_safe * 1.001  # the converged path hugs r_safe
    blind = refine.resample(SC, "general", p, M, Q, gains)
    assert nearest(blind.q) < r_safe * 0.995  # the control: resampled inside r_safe
    r = refine.resample(SC, "general", p, M, Q, gains, no_fly=(ZONE,))
    assert nearest(r.q) >= r_safe
    ok, resid, _ = verify(SC, "general", Q, r.q, r.T, r.tau, gains=gains, no_fly=(ZONE,))
    assert ok, resid
    np.testing.assert_array_equal(r.q[[0, -1]], p.q[[0, -1]])


@pytest.mark.slow
def test_the_nofly_study_at_600_mbit_with_the_converged_discretization_converges():
    """The case of the report (50 s): before, "solver stopped (refined but not verified
    (no_fly_m=0.000828))" after the first refinement; measured now: 3 refinements to
    N = 1107, E = 9498 J."""
    K = len(Scenario().q_U)
    res = list(
        sca.solve(
            Scenario(),
            "general",
            np.full(K, 600.0),
            SolverOptions(backend="cvxpy", no_fly=(ZONE,), discretization="converged"),
        )
    )[-1]
    assert res.converged and res.feasible and res.refinements >= 1, res.status
    assert _min_distance_to_polyline(res.q_m, ZONE[:2]) >= ZONE[2]


@pytest.mark.parametrize(
    "zones",
    [
        ((74.0, 10.0, 5.0), (70.0, 14.0, 5.0)),
        ((70.0, 10.0, 5.0), (70.0, 14.0, 5.0), (70.0, 6.0, 5.0)),
        (
            (70.0, 10.0, 5.0),
            (74.0, 10.0, 5.0),
            (66.0, 10.0, 5.0),
            (70.0, 14.0, 5.0),
            (70.0, 6.0, 5.0),
        ),
    ],
)
def test_overlapping_zones_that_cover_a_ue_leave_a_way_to_it(zones):
    """A second hostile pass: UE 2 at (70, 10) under two, three or five overlapping zones was
    refused as enclosed: its hover point (where two circles cross) saw no corner of the
    detour's polygons, and corners seen only from far around the group were not joined.
    The hover point now is the nearest from which a path leads away."""
    from pipeline.solvers.initial import check_start

    check_start(SC, np.full(SC.K, 10.0), SolverOptions(backend="cvxpy", no_fly=zones))
    recs = list(
        sca.solve(SC, "general", np.full(SC.K, 10.0), SolverOptions(backend="cvxpy", no_fly=zones))
    )
    start, res = recs[0], recs[-1]
    assert _far_enough(start.q_m, zones, SC.Delta_max)
    assert res.feasible and res.converged, res.residuals
    for x, y, r in zones:
        assert _min_distance_to_polyline(res.q_m, (x, y)) >= r
