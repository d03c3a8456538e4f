"""pipeline.model.delivery: the data a plan delivers under instantaneous channels.

Tolerances: every comparison with a Monte Carlo estimate allows 4 of its own standard errors
(a false failure about once in 16,000 runs of one check, and the seeds are fixed, so a run
either always passes or always fails); the 1 % Jensen bound is the issue's acceptance figure
for the default scenario (measured on the Fig. 7 plans: the mean falls 0.02-0.2 % below the
plan under fixed/independent for the IRS techniques, 0.5-1 % for no IRS; the no-IRS gap is
the Rician direct link's own, 1 - E[log2(1 + snr |g|^2)] / log2(1 + snr) = 0.64-0.69 % for
kappa_U = 10 at 100-150 m, computed with 2e6 draws).
"""

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.model.delivery import (
    BLOCKAGE_MODELS,
    FLIGHT_BLOCK,
    LOS_MODELS,
    link_sets,
    los_probabilities,
    verify_plan,
)
from pipeline.solvers.initial import initial_point
from pipeline.solvers.lowcomplexity import plan as low_complexity_plan
from pipeline.study.schema import VERIFY_MODELS, Scenario, SolverOptions

SC = Scenario()


def test_config_knows_the_verifiers_models():
    assert VERIFY_MODELS == {"los": LOS_MODELS, "blockage": BLOCKAGE_MODELS}


def _plans():
    """Real plans on the default scenario that need no SCA solve: Algorithm 2 at Q = 100 and
    the SCA's initial point (hover and transmit at each UE) for general and no IRS."""
    Q = np.full(SC.K, 100.0)
    g = link_gains(SC)
    lc = low_complexity_plan(SC, Q, SolverOptions(), g)
    out = [("low_complexity", lc.q, lc.tau, lc.eta)]
    for t, gains in (("general", g), ("no_irs", g.without_irs())):
        p = initial_point(SC, t, Q, SolverOptions(), gains)
        out.append((t, p.q, p.tau, p.eta))
    return out


@pytest.mark.parametrize(
    "technique,q,tau,eta", _plans(), ids=lambda x: x if isinstance(x, str) else ""
)
def test_mean_is_below_the_plan_within_the_jensen_gap(technique, q, tau, eta):
    """fixed LoS, independent blockage: the model of the closed form, whose R-hat bounds
    E[R] from above (Jensen, eq. (16)); the gap is under 1 % at the default scenario."""
    d = verify_plan(SC, technique, q, tau, eta, np.full(SC.K, 100.0), flights=400, seed=3)
    assert np.all(d.planned_mbit >= 100.0 * (1 - 1e-6))  # the plan meets Q in closed form
    assert np.all(d.mean_mbit <= d.planned_mbit + 4 * d.mean_se_mbit), (d.mean_mbit, d.planned_mbit)
    assert np.all(d.mean_mbit >= 0.99 * d.planned_mbit - 4 * d.mean_se_mbit), (
        d.mean_mbit,
        d.planned_mbit,
        d.mean_se_mbit,
    )


def _hover_plan(n_seg=20, T=1.0, point=(30.0, 40.0)):
    """Hover at one point for n_seg segments, every one given to UE 1 (no IRS)."""
    q = np.tile(np.asarray(point, float), (n_seg + 1, 1))
    tau = np.zeros((n_seg, SC.K))
    tau[:, 0] = T
    return q, tau


@pytest.mark.parametrize("los", LOS_MODELS)
def test_static_blockage_in_one_cell_is_bernoulli(los):
    """A hover-only plan in one cell: the direct link is LoS for the whole flight or for none
    of it, so UE 1 gets nothing with probability 1 - p, and otherwise all of its segments."""
    q, tau = _hover_plan()
    F = 4000
    d = verify_plan(
        SC,
        "no_irs",
        q,
        tau,
        None,
        np.full(SC.K, 1.0),
        flights=F,
        los=los,
        blockage="static",
        blockage_cell_m=10.0,
        seed=11,
    )
    p = float(los_probabilities(SC, q[:1], los)[0][0, 0])
    zero = d.delivered_mbit[:, 0] == 0.0
    se = np.sqrt(p * (1 - p) / F)
    assert abs(zero.mean() - (1 - p)) <= 4 * se, (zero.mean(), 1 - p)
    assert np.all(d.delivered_mbit[:, 1:] == 0.0)  # the other UEs were never served
    # a flight with LoS got every segment: about N times one segment's rate, never a fraction
    one_segment = d.delivered_mbit[~zero, 0] / 20.0
    assert one_segment.min() > 0.5 * np.median(one_segment)
    # independent blockage: a zero delivery needs all 20 segments blocked, (1 - p)^20
    ind = verify_plan(
        SC,
        "no_irs",
        q,
        tau,
        None,
        np.full(SC.K, 1.0),
        flights=F,
        los=los,
        blockage="independent",
        seed=11,
    )
    assert (ind.delivered_mbit[:, 0] == 0.0).mean() <= (1 - p) ** 20 + 4 / np.sqrt(F)
    assert abs(ind.mean_mbit[0] - d.mean_mbit[0]) <= 4 * np.hypot(
        ind.mean_se_mbit[0], d.mean_se_mbit[0]
    )


@pytest.mark.parametrize("cell_m", [10.0, 1e-300])
def test_static_cells_share_states_and_separate_cells_do_not(cell_m):
    """Two hover points 50 m apart (two cells of 10 m): the states of the two halves are
    independent, so P(nothing at all) = (1 - p)^2; within a half they are one state.  A tiny
    cell gives the same two cells (the positions of a half are equal); an integer cell index
    once overflowed there and merged both halves into one cell (P = 1 - p)."""
    q1, tau1 = _hover_plan(10, point=(30.0, 40.0))
    q2, tau2 = _hover_plan(10, point=(80.0, 40.0))
    q = np.vstack([q1[:-1], q2])
    tau = np.vstack([tau1, tau2])
    F = 4000
    d = verify_plan(
        SC,
        "no_irs",
        q,
        tau,
        None,
        np.full(SC.K, 1.0),
        flights=F,
        los="fixed",
        blockage="static",
        blockage_cell_m=cell_m,
        seed=5,
    )
    p = float(link_gains(SC).p_U[0])
    zero = (d.delivered_mbit[:, 0] == 0.0).mean()
    assert abs(zero - (1 - p) ** 2) <= 4 * np.sqrt((1 - p) ** 2 * (1 - (1 - p) ** 2) / F)


def test_seeds_make_it_deterministic_and_flights_do_not_depend_on_F():
    technique, q, tau, eta = _plans()[0]
    Q = np.full(SC.K, 100.0)
    for los in LOS_MODELS:
        for bl in BLOCKAGE_MODELS:
            a = verify_plan(
                SC, technique, q, tau, eta, Q, flights=150, los=los, blockage=bl, seed=7
            )
            b = verify_plan(
                SC, technique, q, tau, eta, Q, flights=150, los=los, blockage=bl, seed=7
            )
            assert np.array_equal(a.delivered_mbit, b.delivered_mbit)
            c = verify_plan(
                SC,
                technique,
                q,
                tau,
                eta,
                Q,
                flights=FLIGHT_BLOCK + 1,
                los=los,
                blockage=bl,
                seed=7,
            )
            assert np.array_equal(c.delivered_mbit, a.delivered_mbit[: FLIGHT_BLOCK + 1])
            other = verify_plan(
                SC, technique, q, tau, eta, Q, flights=150, los=los, blockage=bl, seed=8
            )
            assert not np.array_equal(other.delivered_mbit, a.delivered_mbit)


def test_link_sets_follow_the_closed_form():
    N, W, K = 5, 4, 3
    tau = np.ones((N, K))
    eta = np.zeros((N, W, K))
    eta[:, 1, :] = 1.0
    X, mask = link_sets("general", tau, None, W)
    assert X.shape == (N, 1, K) and mask.tolist() == [[True] * W]
    X, mask = link_sets("no_irs", tau, None, W)
    assert not mask.any()
    X, mask = link_sets("matching", tau, eta, W)
    assert X.shape == (N, W, K) and np.array_equal(mask, np.eye(W, dtype=bool))
    X, mask = link_sets("low_complexity", tau, None, W)  # Algorithm 2 without IRS pairs
    assert not mask.any() and X.shape == (N, 1, K)


def test_geometric_los_is_higher_overhead_than_fixed():
    """eq. (6): p(theta) at 90 degrees is ~1, above the fixed-angle p_U = 0.750."""
    overhead = np.asarray([SC.q_U[0]], float)
    p_fixed = los_probabilities(SC, overhead, "fixed")[0][0, 0]
    p_geo = los_probabilities(SC, overhead, "geometric")[0][0, 0]
    assert p_fixed == pytest.approx(0.750, abs=1e-3) and p_geo > 0.99


def test_bad_settings_raise():
    technique, q, tau, eta = _plans()[0]
    Q = np.full(SC.K, 1.0)
    for kw in (
        {"los": "bogus"},
        {"blockage": "bogus"},
        {"flights": 1},
        {"blockage": "static", "blockage_cell_m": 0.0},
    ):
        with pytest.raises(ValueError):
            verify_plan(SC, technique, q, tau, eta, Q, **kw)


def test_no_irs_scenario_is_verified_on_the_direct_link():
    sc = dataclasses.replace(SC, q_I=())
    q, tau = _hover_plan(4)
    d = verify_plan(sc, "general", q, tau, None, np.full(sc.K, 1.0), flights=20, seed=1)
    assert d.delivered_mbit.shape == (20, sc.K) and np.all(d.delivered_mbit >= 0)
    # the direct link alone: the same flights as the no-IRS benchmark, and UE 1 got data
    direct = verify_plan(sc, "no_irs", q, tau, None, np.full(sc.K, 1.0), flights=20, seed=1)
    np.testing.assert_array_equal(d.delivered_mbit, direct.delivered_mbit)
    assert d.mean_mbit[0] > 0 and np.all(d.delivered_mbit[:, 1:] == 0.0)


def test_statistics_of_a_known_sample():
    """The statistics of Delivery on data whose answers are known by construction: UE 1
    delivers 1..1000 Mbit (one flight each), UE 2 exactly Q in every flight."""
    from pipeline.model.delivery import MET_RTOL, Delivery

    F = 1000
    x = np.arange(1.0, F + 1.0)
    Q = np.array([900.5, 7.0])
    d = Delivery(np.column_stack([x, np.full(F, 7.0 * (1 - MET_RTOL / 2))]), Q.copy(), Q)
    assert d.flights == F
    np.testing.assert_allclose(d.mean_mbit, [500.5, 7.0 * (1 - MET_RTOL / 2)])
    np.testing.assert_allclose(d.mean_se_mbit[0], np.std(x, ddof=1) / np.sqrt(F))
    assert d.mean_se_mbit[1] <= 1e-12  # a constant sample (up to the rounding of std)
    # 5th percentile of 1..1000 (linear interpolation: 1 + 0.05 * 999); for a uniform sample
    # its standard error is about sqrt(F p (1 - p)) order statistics = 6.9 Mbit here
    assert d.p5_mbit[0] == pytest.approx(50.95)
    assert d.p5_se_mbit[0] == pytest.approx(np.sqrt(F * 0.05 * 0.95), rel=0.1)
    # UE 1 meets 900.5 in flights 901..1000; UE 2 meets Q within the solver's tolerance
    np.testing.assert_allclose(d.p_met, [0.1, 1.0])
    np.testing.assert_allclose(d.p_met_se, [np.sqrt(0.1 * 0.9 / F), 0.0])
    assert d.p_all_met == pytest.approx(0.1)
