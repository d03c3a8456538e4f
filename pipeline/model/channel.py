"""Channel model of Sec. II-III: LoS probability, Rician amplitude mean, link gains.

All functions are pure numpy.  A *scenario* argument is any object with the attributes of
:class:`pipeline.study.schema.Scenario` (duck-typed, so this module imports nothing of the package).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import i0e, i1e


def los_probability(theta_deg, a: float, b: float):
    """LoS existence probability, eq. (6): p = 1 / (1 + a exp(-b (theta - a))).

    ``theta_deg`` is the elevation angle [deg]; ``a``, ``b`` the environment parameters [-].
    """
    theta_deg = np.asarray(theta_deg, dtype=float)
    return 1.0 / (1.0 + a * np.exp(-b * (theta_deg - a)))


def elevation_deg(d, dh):
    """Elevation angle theta = (180/pi) asin(dh / d) [deg] for distance ``d`` and height gap
    ``dh`` [m]."""
    return np.degrees(np.arcsin(np.clip(np.asarray(dh, float) / np.asarray(d, float), -1.0, 1.0)))


def rician_mean(kappa):
    """Mean mu(kappa) of a unit-power Rician amplitude with K-factor ``kappa`` [-].

    mu = (1/2) sqrt(pi / (kappa + 1)) [(1 + kappa) I0(kappa/2) + kappa I1(kappa/2)] e^{-kappa/2},
    evaluated with exponentially scaled Bessel functions so that it is stable for large kappa
    (mu -> 1 as kappa -> inf; mu(0) = sqrt(pi)/2, the Rayleigh mean).
    """
    k = np.asarray(kappa, dtype=float)
    return 0.5 * np.sqrt(np.pi / (k + 1.0)) * ((1.0 + k) * i0e(k / 2.0) + k * i1e(k / 2.0))


def noise_power_w(sc) -> float:
    """B sigma^2 [W] from sigma^2 [dBm/Hz] and B [Hz]."""
    return sc.B * 10.0 ** ((sc.sigma2_dBm_Hz - 30.0) / 10.0)


def distances(q, points, h_uav: float, h_points) -> np.ndarray:
    """3-D distances [m] (d_{I,n}, d_{U,n} of eqs. (36)-(37)) between UAV
    positions ``q`` [N x 2] at ``h_uav`` and ``points`` [P x 2].

    Returns [N x P]; ``h_points`` is a scalar or [P] height [m].
    """
    q = np.asarray(q, dtype=float)
    pts = np.asarray(points, dtype=float)
    dh = h_uav - np.broadcast_to(np.asarray(h_points, float), (pts.shape[0],))
    diff = q[:, None, :] - pts[None, :, :]
    return np.sqrt(np.einsum("npc,npc->np", diff, diff) + dh[None, :] ** 2)


@dataclass(frozen=True)
class LinkGains:
    """Time-independent link constants of eqs. (21)-(24).

    Rate-model form: a link i with distance d_i contributes eps_i d_i^{-alpha_i} to the
    expected SNR and zeta_i d_i^{-alpha_i/2} to the coherent cross terms.
    ``eps_U = gamma_U^2``, ``zeta_U = gamma'_U`` [m^alpha_U]; ``eps_I[w, k] = gamma_I^2``,
    ``zeta_I[w, k] = gamma'_I`` for IRS w serving UE k (they contain the fixed IRS-UE distance
    d_wk^{-alpha}).  ``p_U`` [K], ``p_I`` [W] are the LoS probabilities used by the rate.
    """

    eps_U: float
    zeta_U: float
    eps_I: np.ndarray  # [W, K]
    zeta_I: np.ndarray  # [W, K]
    p_U: np.ndarray  # [K]
    p_I: np.ndarray  # [W]
    alpha_U: float
    alpha_I: float
    B: float  # [Hz]

    def without_irs(self) -> "LinkGains":
        """The no-IRS benchmark of Sec. V: p_I = 0 (UAV-IRS links never exist)."""
        return LinkGains(
            self.eps_U,
            self.zeta_U,
            self.eps_I,
            self.zeta_I,
            self.p_U,
            np.zeros_like(self.p_I),
            self.alpha_U,
            self.alpha_I,
            self.B,
        )


def E_C2_factor(M: int, kappa_I: float, kappa: float, option: str) -> float:
    """E[C^2] / (M mu(kappa_I) mu(kappa))^2 scale: returns E[C^2] itself (C of eq. (18)).

    ``paper``: mu_I^2 + 1 (as printed under eq. gam4); ``exact``: mu_I^2 + M (1 - mu_I1^2 mu^2),
    the second moment of a sum of M i.i.d. products of unit-power Rician amplitudes.
    """
    m1, m2 = rician_mean(kappa_I), rician_mean(kappa)
    mu_I = M * m1 * m2
    if option == "paper":
        return float(mu_I**2 + 1.0)
    if option == "exact":
        return float(mu_I**2 + M * (1.0 - (m1 * m2) ** 2))
    raise ValueError(f"E_C2 option must be 'paper' or 'exact', got {option!r}")


def link_gains(sc, E_C2: str | None = None) -> LinkGains:
    """Link constants (eqs. (21)-(24)) for every IRS-UE pair of scenario ``sc``.

    The LoS probabilities are taken at the paper's fixed average elevation angles theta_U,
    theta_I (Sec. III-A, "fix the probabilities with the average elevation angles").
    """
    option = E_C2 or sc.E_C2
    q_U = np.asarray(sc.q_U, float)
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    W, K = q_I.shape[0], q_U.shape[0]
    snr0 = sc.beta_0 * sc.P_c / noise_power_w(sc)  # beta_0 P_c / (B sigma^2)
    eps_U = snr0
    zeta_U = np.sqrt(snr0) * float(rician_mean(sc.kappa_U))
    # fixed IRS-UE distances d_wk [m]
    d_wk = distances(q_I, q_U, sc.H_I, sc.H_U) if W else np.zeros((0, K))
    base = sc.beta_0**2 * sc.P_c / (d_wk**sc.alpha * noise_power_w(sc))  # [W, K]
    mu_I = sc.M * float(rician_mean(sc.kappa_I) * rician_mean(sc.kappa))
    eps_I = base * E_C2_factor(sc.M, sc.kappa_I, sc.kappa, option)
    zeta_I = np.sqrt(base) * mu_I
    p_U = np.full(K, float(los_probability(sc.theta_U, sc.a_U, sc.b_U)))
    p_I = np.full(W, float(los_probability(sc.theta_I, sc.a_I, sc.b_I)))
    return LinkGains(
        float(eps_U),
        float(zeta_U),
        eps_I,
        zeta_I,
        p_U,
        p_I,
        float(sc.alpha_U),
        float(sc.alpha_I),
        float(sc.B),
    )
