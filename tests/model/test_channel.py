"""pipeline.model.channel: LoS probability, Rician mean, link gains (eqs. los prob, gam1-gam4)."""

import numpy as np
import pytest

from pipeline.model.channel import (
    E_C2_factor,
    elevation_deg,
    link_gains,
    los_probability,
    noise_power_w,
    rician_mean,
)
from pipeline.study.schema import Scenario

SC = Scenario()


def test_fixed_angle_los_probabilities():
    # docs/design.md section 2 sanity figures p_U = 0.750, p_I = 0.987 (Sec. V parameters);
    # quoted to 3 decimals, so the tolerance is half a unit in the last digit.
    assert los_probability(SC.theta_U, SC.a_U, SC.b_U) == pytest.approx(0.750, abs=5e-4)
    assert los_probability(SC.theta_I, SC.a_I, SC.b_I) == pytest.approx(0.987, abs=5e-4)


def test_los_probability_from_geometry():
    # straight above: theta = 90 deg; and the probability grows with the elevation angle
    assert elevation_deg(80.0, 80.0) == pytest.approx(90.0)
    assert elevation_deg(2.0, 1.0) == pytest.approx(30.0)
    th = np.linspace(5, 90, 30)
    assert np.all(np.diff(los_probability(th, SC.a_U, SC.b_U)) > 0)


def test_rician_mean_golden_values():
    # docs/design.md section 2: mean of a unit-power Rician amplitude at kappa = 10 is 0.9776
    # (4 decimals quoted -> tolerance 5e-5).
    assert rician_mean(10.0) == pytest.approx(0.9776, abs=5e-5)
    # kappa = 0 is Rayleigh with E|g|^2 = 1: mean sqrt(pi)/2 exactly (up to rounding)
    assert rician_mean(0.0) == pytest.approx(np.sqrt(np.pi) / 2, rel=1e-14)


def test_rician_mean_large_kappa_is_stable():
    # Unscaled Bessel functions overflow near kappa/2 ~ 700; the scaled form must not.
    # Large-K asymptote of the Rice mean: nu + sigma^2/(2 nu) with nu^2 = K/(K+1),
    # sigma^2 = 1/(2(K+1)); its error is O(K^-2), so the tolerance is K^-2 plus rounding.
    for k in (1e4, 1e6, 1e9):
        mu = float(rician_mean(k))
        nu = np.sqrt(k / (k + 1))
        assert np.isfinite(mu) and mu < 1.0
        assert mu == pytest.approx(nu + 1 / (4 * (k + 1) * nu), abs=1.0 / k**2 + 1e-14)
    assert np.all(np.diff(rician_mean(np.logspace(-2, 6, 50))) > 0)


def test_E_C2_options():
    m1, m2 = rician_mean(SC.kappa_I), rician_mean(SC.kappa)
    mu_I = SC.M * m1 * m2
    assert E_C2_factor(SC.M, SC.kappa_I, SC.kappa, "paper") == pytest.approx(mu_I**2 + 1, rel=1e-15)
    # exact: M E[x^2] + M(M-1) E[x]^2 with E[x^2] = 1 (unit-power factors)
    exact = SC.M + SC.M * (SC.M - 1) * (m1 * m2) ** 2
    assert E_C2_factor(SC.M, SC.kappa_I, SC.kappa, "exact") == pytest.approx(exact, rel=1e-12)
    # one element: C = |g_I||g|, E[C^2] = 1 exactly
    assert E_C2_factor(1, SC.kappa_I, SC.kappa, "exact") == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError):
        E_C2_factor(SC.M, SC.kappa_I, SC.kappa, "other")


def test_link_gains_match_eqs_gam1_to_gam4():
    # -174 dBm/Hz over 1 MHz: 10^(-17.4) mW/Hz * 1e6 Hz = 10^(-14.4) W
    assert noise_power_w(SC) == pytest.approx(10**-14.4, rel=1e-12)
    g = link_gains(SC)
    snr0 = SC.beta_0 * SC.P_c / 10**-14.4
    assert g.eps_U == pytest.approx(snr0, rel=1e-12)  # gamma_U^2, eq. (21)
    assert g.zeta_U == pytest.approx(np.sqrt(snr0) * rician_mean(SC.kappa_U), rel=1e-12)
    # IRS 0 at (15, 75, 20), UE 0 at (10, 70, 0): d_wk^2 = 25 + 25 + 400
    d = np.sqrt(450.0)
    base = SC.beta_0**2 * SC.P_c / (d**SC.alpha * 10**-14.4)
    mu_I = SC.M * rician_mean(SC.kappa_I) * rician_mean(SC.kappa)
    assert g.eps_I[0, 0] == pytest.approx(base * (mu_I**2 + 1), rel=1e-12)  # gamma_I^2
    assert g.zeta_I[0, 0] == pytest.approx(np.sqrt(base) * mu_I, rel=1e-12)  # gamma'_I
    assert g.eps_I.shape == (SC.W, SC.K)
    assert np.all(g.without_irs().p_I == 0) and np.all(g.p_I > 0)
