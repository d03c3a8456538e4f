"""pipeline.model.montecarlo: instantaneous-channel simulator vs the closed form."""

import numpy as np
import pytest

from pipeline.model.channel import E_C2_factor, distances, link_gains, los_probability, rician_mean
from pipeline.model.montecarlo import (
    geometric_los,
    monte_carlo_rate,
    monte_carlo_rates,
    rician_amplitude,
)
from pipeline.model.rate import rate_general
from pipeline.study.schema import Scenario

# Fig. 2 geometry (docs/design.md section 2): UE at (250, 0), IRS at (245, 0)
SISU = Scenario(q_U=((250.0, 0.0),), q_I=((245.0, 0.0),))
P_U = float(los_probability(SISU.theta_U, SISU.a_U, SISU.b_U))
P_I = float(los_probability(SISU.theta_I, SISU.a_I, SISU.b_I))
Z = 4.0  # standard errors: a 4-sigma excursion has probability ~6e-5 per comparison


def _closed(sc, q):
    d_U = distances(q, sc.q_U, sc.H_A, sc.H_U)
    d_I = distances(q, sc.q_I, sc.H_A, sc.H_I)
    return rate_general(link_gains(sc), d_U, d_I)[:, 0]


def test_rician_amplitude_moments():
    rng = np.random.default_rng(1)
    n = 200_000
    for k in (0.0, 5.0, 30.0):
        a = rician_amplitude(k, n, rng)
        # mean vs mu(kappa): within Z standard errors of the sample mean
        assert abs(a.mean() - rician_mean(k)) < Z * a.std() / np.sqrt(n)
        # unit power, E|g|^2 = 1
        assert abs((a**2).mean() - 1.0) < Z * (a**2).std() / np.sqrt(n)


def test_exact_second_moment_of_C():
    # C = sum_m |g_I,m||g_m| with M = 4 Rayleigh (kappa = 0) factors: the "exact" E[C^2]
    # option must match the sample second moment; the paper's mu_I^2 + 1 is off by
    # M (1 - mu^4) - 1 = 0.53 here, ~10 standard errors, and must not.
    rng = np.random.default_rng(2)
    n, M = 400_000, 4
    C = np.sum(rician_amplitude(0.0, (n, M), rng) * rician_amplitude(0.0, (n, M), rng), axis=1)
    se = (C**2).std() / np.sqrt(n)
    assert abs((C**2).mean() - E_C2_factor(M, 0.0, 0.0, "exact")) < Z * se
    assert abs((C**2).mean() - E_C2_factor(M, 0.0, 0.0, "paper")) > Z * se


def test_monte_carlo_agrees_with_closed_form_sisu():
    # The closed form is the Jensen upper bound of eq. (16) (with a CLT approximation
    # of C, exact in the first two moments): Monte Carlo may exceed it only by noise
    # (Z standard errors), and the issue requires the bound to be within 1 % of it.
    x = np.array([0.0, 120.0, 245.0, 500.0])
    q = np.column_stack([x, np.zeros_like(x)])
    mc = monte_carlo_rate(SISU, q, P_U, P_I, draws=2000, seed=11)
    cf = _closed(SISU, q)
    assert np.all(cf - mc.mean_bps > -Z * mc.stderr_bps)
    assert np.all(cf - mc.mean_bps < 0.01 * mc.mean_bps)
    # 2000 draws resolve the rate to well under the 1 % being tested
    assert np.all(mc.stderr_bps < 0.0025 * mc.mean_bps)


def test_all_blocked_gives_zero_and_irs_helps():
    q = np.array([[100.0, 0.0]])
    assert monte_carlo_rate(SISU, q, 0.0, 0.0, draws=50).mean_bps[0] == 0.0
    r = monte_carlo_rates(SISU, q, {"direct": (1.0, 0.0), "both": (1.0, 1.0)}, draws=500)
    # common random numbers: with the IRS present every draw is larger
    assert r["both"].mean_bps[0] > r["direct"].mean_bps[0]
    none = monte_carlo_rate(SISU, q, 1.0, 1.0, irs=[], draws=500)
    assert none.mean_bps[0] < r["both"].mean_bps[0]


def test_seeding_is_reproducible_and_per_position():
    q = np.array([[0.0, 0.0], [250.0, 0.0], [400.0, 0.0]])
    a = monte_carlo_rate(SISU, q, P_U, P_I, draws=300, seed=5)
    b = monte_carlo_rate(SISU, q, P_U, P_I, draws=300, seed=5)
    np.testing.assert_array_equal(a.mean_bps, b.mean_bps)
    # position n uses child n of SeedSequence(seed): evaluating fewer positions changes nothing
    c = monte_carlo_rate(SISU, q[:1], P_U, P_I, draws=300, seed=5)
    assert c.mean_bps[0] == a.mean_bps[0]
    d = monte_carlo_rate(SISU, q, P_U, P_I, draws=300, seed=6)
    assert not np.array_equal(a.mean_bps, d.mean_bps)


def test_geometric_los_probabilities():
    q = np.array([[245.0, 0.0], [0.0, 0.0]])
    p_U, p_I = geometric_los(SISU, q)
    # straight above the IRS: theta_I = 90 deg
    assert p_I[0, 0] == pytest.approx(float(los_probability(90.0, SISU.a_I, SISU.b_I)))
    # far away the elevation is low and the UE link is mostly blocked
    assert p_U[1] < 0.05 < p_U[0]
