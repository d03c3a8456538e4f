"""Instantaneous-channel Monte Carlo simulator of the achievable rate (Fig. 2, verification).

Draws the small-scale channels of eqs. (4)-(5) -- unit-power Rician with random
LoS phases psi and CN(0, 1) scattering -- for the UAV-UE link and for the M elements of every
UAV-IRS and IRS-UE link, draws the LoS states s_U ~ Bernoulli(p_U), s_I,w ~ Bernoulli(p_I,w)
(nu_i = 0, Sec. II-A), applies the optimal phase shifts of eq. (13), so that
eq. (17) holds:

    |h| = s_U |h_U| + sum_w s_I,w sum_m |h_I,w,m| |h_w,m|,

and averages the instantaneous rate R = B log2(1 + P_c |h|^2 / (B sigma^2)) [bit/s].
Nothing here uses the Jensen bound or the CLT: it is the reference the closed form
(:mod:`pipeline.model.rate`) is checked against.

Pure numpy; a *scenario* argument is any object with the attributes of
:class:`pipeline.study.schema.Scenario`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.channel import distances, elevation_deg, los_probability, noise_power_w


@dataclass(frozen=True)
class MonteCarloRate:
    """Sample-mean rate and its standard error per UAV position, both [N] [bit/s]."""

    mean_bps: np.ndarray
    stderr_bps: np.ndarray
    draws: int


def rician_amplitude(kappa: float, shape, rng: np.random.Generator) -> np.ndarray:
    """|g| of unit-power Rician samples, eqs. (4)-(5) [-]:

    g = sqrt(kappa/(kappa+1)) exp(j psi) + sqrt(1/(kappa+1)) g_bar, psi ~ U[0, 2 pi) (random
    LoS phase), g_bar ~ CN(0, 1); E|g|^2 = 1.  Computed in real arithmetic.
    """
    psi = rng.uniform(0.0, 2.0 * np.pi, size=shape)
    los = np.sqrt(kappa / (kappa + 1.0))
    sd = np.sqrt(0.5 / (kappa + 1.0))  # per real dimension
    re = sd * rng.standard_normal(shape)
    re += los * np.cos(psi)
    im = sd * rng.standard_normal(shape)
    im += los * np.sin(psi)
    return np.hypot(re, im)


def draw_amplitudes(sc, d_U: float, d_I, d_wk, draws: int, rng: np.random.Generator):
    """Fading amplitudes at one UAV position with every LoS path present [-]:

    returns |h_U| [draws] and C_w = sum_m |h_I,w,m| |h_w,m| [draws x W] (eq. channel const,
    the optimal phases of eq. (13) make the M reflected terms add coherently to the
    direct one).  Large-scale fading eqs. (1)-(3): h = sqrt(beta_0 d^-alpha_i) g, with
    ``d_U`` [m], ``d_I`` [W] UAV-IRS and ``d_wk`` [W] IRS-UE distances [m]; M = ``sc.M``.
    """
    d_I = np.atleast_1d(np.asarray(d_I, float))
    d_wk = np.atleast_1d(np.asarray(d_wk, float))
    W, M = d_I.shape[0], int(sc.M)
    # the phase of h_U is irrelevant once the IRS phases align to it
    h_U = np.sqrt(sc.beta_0 * d_U ** (-sc.alpha_U)) * rician_amplitude(sc.kappa_U, draws, rng)
    if not W:
        return h_U, np.zeros((draws, 0))
    g_I = rician_amplitude(sc.kappa_I, (draws, W, M), rng)
    g_wk = rician_amplitude(sc.kappa, (draws, W, M), rng)
    scale = np.sqrt(sc.beta_0 * d_I ** (-sc.alpha_I)) * np.sqrt(sc.beta_0 * d_wk ** (-sc.alpha))
    return h_U, np.einsum("dwm,dwm->dw", g_I, g_wk) * scale


def rates_from_amplitudes(sc, h_U, C, s_U, s_I) -> np.ndarray:
    """Instantaneous rate R = B log2(1 + P_c |h|^2 / (B sigma^2)) [bit/s] with
    |h| = s_U |h_U| + sum_w s_I,w C_w (eq. channel const); ``s_U`` [draws], ``s_I``
    [draws x W] LoS states in {0, 1} (nu_i = 0: a blocked UAV link carries nothing)."""
    amp = s_U * h_U + np.sum(s_I * C, axis=1)
    return sc.B * np.log2(1.0 + sc.P_c * amp**2 / noise_power_w(sc))


def geometric_los(sc, q, k: int = 0, irs=None):
    """Per-position LoS probabilities from the elevation angle, eq. (6) [-].

    theta_i = (180/pi) asin((H_A - H_i)/d_i).  ``q`` [N x 2] UAV positions [m]; returns
    p_U [N] for UE ``k`` and p_I [N x W] for the IRSs ``irs`` (indices; default all).
    """
    q = np.asarray(q, float).reshape(-1, 2)
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    q_I = q_I if irs is None else q_I[list(irs)]
    d_U = distances(q, np.asarray(sc.q_U, float)[k : k + 1], sc.H_A, sc.H_U)[:, 0]
    p_U = los_probability(elevation_deg(d_U, sc.H_A - sc.H_U), sc.a_U, sc.b_U)
    d_I = distances(q, q_I, sc.H_A, sc.H_I)
    p_I = los_probability(elevation_deg(d_I, sc.H_A - sc.H_I), sc.a_I, sc.b_I)
    return p_U, p_I


def monte_carlo_rates(
    sc, q, los: dict, k: int = 0, irs=None, draws: int = 2000, seed: int = 0
) -> dict:
    """Monte Carlo expected rate of UE ``k`` at UAV positions ``q`` [N x 2] [m], for several
    LoS-probability models at once.

    ``los`` maps a name to ``(p_U, p_I)``: ``p_U`` scalar or [N], ``p_I`` scalar, [W'] or
    [N x W'] [-].  Pass the fixed-angle values of
    :func:`pipeline.model.channel.los_probability` at theta_U, theta_I to compare with the
    closed form, or :func:`geometric_los` for the per-position model.  All models share the
    same fading draws and the same uniforms for the LoS states (common random numbers), so
    their difference is estimated with little noise.  ``irs``: indices of the IRSs that serve
    UE k (default all: the general case of Sec. IV-A; ``[]`` is the no-IRS benchmark).  Each
    position gets its own child of ``SeedSequence(seed)``, so a position's result does not
    depend on how many positions are evaluated.  Returns name -> :class:`MonteCarloRate`.
    """
    q = np.asarray(q, float).reshape(-1, 2)
    N = q.shape[0]
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    q_I = q_I if irs is None else q_I[list(irs)]
    W = q_I.shape[0]
    q_k = np.asarray(sc.q_U, float)[k : k + 1]
    d_U = distances(q, q_k, sc.H_A, sc.H_U)[:, 0]
    d_I = distances(q, q_I, sc.H_A, sc.H_I) if W else np.zeros((N, 0))
    d_wk = distances(q_I, q_k, sc.H_I, sc.H_U)[:, 0] if W else np.zeros(0)
    probs = {
        name: (
            np.broadcast_to(np.asarray(pu, float), (N,)),
            np.broadcast_to(np.asarray(pi, float), (N, W)),
        )
        for name, (pu, pi) in los.items()
    }
    children = np.random.SeedSequence(seed).spawn(N)
    mean = {name: np.empty(N) for name in los}
    se = {name: np.empty(N) for name in los}
    for n in range(N):
        rng = np.random.default_rng(children[n])
        h_U, C = draw_amplitudes(sc, d_U[n], d_I[n], d_wk, draws, rng)
        u_U, u_I = rng.random(draws), rng.random((draws, W))
        for name, (pu, pi) in probs.items():
            R = rates_from_amplitudes(sc, h_U, C, u_U < pu[n], u_I < pi[n])
            mean[name][n] = R.mean()
            se[name][n] = R.std(ddof=1) / np.sqrt(draws) if draws > 1 else np.nan
    return {name: MonteCarloRate(mean[name], se[name], int(draws)) for name in los}


def monte_carlo_rate(
    sc, q, p_U, p_I, k: int = 0, irs=None, draws: int = 2000, seed: int = 0
) -> MonteCarloRate:
    """Monte Carlo expected rate [bit/s] (mean and standard error, [N]) of UE ``k`` at UAV
    positions ``q`` [N x 2] [m] with LoS probabilities ``p_U``, ``p_I`` [-]; see
    :func:`monte_carlo_rates`."""
    return monte_carlo_rates(sc, q, {"p": (p_U, p_I)}, k, irs, draws, seed)["p"]
