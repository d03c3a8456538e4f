"""Closed-form expected rate R-hat (Jensen + CLT): eqs. (19)-(20), and their MIMU
form, eqs. (55)-(56).

One function, :func:`expected_rate`, evaluates the state sum over s in {0,1}^L for any set of
L links (the direct UAV-UE link plus any subset of IRSs) and its gradient with respect to the
link distances (Appendix B, eqs. (77)-(81)).  The general (all IRSs), matching (one IRS) and
no-IRS (p_I = 0) rates of the paper are thin wrappers around it.  Rates are in [bit/s] (B included).
"""

from __future__ import annotations

import itertools

import numpy as np

from pipeline.model.channel import LinkGains, link_gains

LN2 = np.log(2.0)


def _states(p: np.ndarray):
    """Binary states s in {0,1}^L with non-zero probability, and their probabilities."""
    L = p.shape[0]
    S = np.array(list(itertools.product((0.0, 1.0), repeat=L))).reshape(-1, L)
    prob = np.prod(np.where(S == 1.0, p[None, :], 1.0 - p[None, :]), axis=1)
    keep = prob > 0.0
    return S[keep], prob[keep]


def expected_rate(d, p, eps, zeta, alpha, B: float, grad: bool = False):
    """R-hat = B sum_s prod_i p_i^{s_i} (1-p_i)^{1-s_i} log2(1 + gamma_s)  [bit/s], eqs. (38)-(39).

    gamma_s = sum_i s_i eps_i d_i^{-alpha_i} + sum_i sum_{j != i} s_i s_j zeta_i zeta_j
    d_i^{-alpha_i/2} d_j^{-alpha_j/2}.  ``d`` [..., L] distances [m] (or their slack upper
    bounds u, v of (P2)); ``p``, ``eps``, ``zeta``, ``alpha`` [L] per link.  With ``grad`` it
    also returns dR/dd [..., L] [bit/s/m] (Appendix B, chain rule through a_i = d_i^{-alpha_i/2}).
    """
    d = np.asarray(d, dtype=float)
    p, eps, zeta, alpha = (np.asarray(x, dtype=float) for x in (p, eps, zeta, alpha))
    S, prob = _states(p)
    a = d ** (-alpha / 2.0)  # [..., L]
    lin = (a * zeta) @ S.T  # [..., states]  sum_i s_i zeta_i a_i
    quad = (a * a * (eps - zeta * zeta)) @ S.T  # sum_i s_i (eps_i - zeta_i^2) a_i^2
    snr = quad + lin * lin
    R = B * (np.log1p(snr) / LN2) @ prob
    if not grad:
        return R
    w = prob / LN2 / (1.0 + snr)  # [..., states]
    # dgamma_s/da_i = s_i (2 (eps_i - zeta_i^2) a_i + 2 zeta_i lin_s)
    dR_da = 2.0 * (a * (eps - zeta * zeta)) * (w @ S) + 2.0 * zeta * ((w * lin) @ S)
    dR_dd = B * dR_da * (-alpha / 2.0) * a / d
    return R, dR_dd


def rate_general(g: LinkGains, d_U, d_I, grad: bool = False):
    """General IRS usage (Sec. IV-A, eqs. (55)-(56)): all W IRSs serve UE k.
    d_U [N,K], d_I [N,W] [m].

    Returns R [N,K] [bit/s]; with ``grad`` also dR/dd_U [N,K] and dR/dd_I [N,K,W].
    """
    d_U = np.asarray(d_U, float)
    d_I = np.asarray(d_I, float)
    N, K = d_U.shape
    W = d_I.shape[1]
    R = np.empty((N, K))
    gU = np.empty((N, K))
    gI = np.empty((N, K, W))
    for k in range(K):
        d = np.concatenate([d_U[:, k : k + 1], d_I], axis=1)
        p = np.concatenate([[g.p_U[k]], g.p_I])
        eps = np.concatenate([[g.eps_U], g.eps_I[:, k]])
        zeta = np.concatenate([[g.zeta_U], g.zeta_I[:, k]])
        alpha = np.concatenate([[g.alpha_U], np.full(W, g.alpha_I)])
        out = expected_rate(d, p, eps, zeta, alpha, g.B, grad)
        if grad:
            R[:, k], dd = out
            gU[:, k], gI[:, k, :] = dd[:, 0], dd[:, 1:]
        else:
            R[:, k] = out
    return (R, gU, gI) if grad else R


def _pair_rate(g: LinkGains, d_U_k, d_I_w, w: int, k: int, grad: bool):
    """eq. (19) of UE k through IRS w alone (plus direct), d_U_k, d_I_w [N] [m]: R [N]
    [bit/s], with ``grad`` also (R, dR/dd [N, 2]) (direct, IRS)."""
    d = np.stack([d_U_k, d_I_w], axis=1)
    p = np.array([g.p_U[k], g.p_I[w]])
    eps = np.array([g.eps_U, g.eps_I[w, k]])
    zeta = np.array([g.zeta_U, g.zeta_I[w, k]])
    alpha = np.array([g.alpha_U, g.alpha_I])
    return expected_rate(d, p, eps, zeta, alpha, g.B, grad)


def rate_matching(g: LinkGains, d_U, d_I, grad: bool = False):
    """IRS matching (Sec. IV-B, (P6)-(P7)): R-hat_{nwk} = eq. (19) for IRS w alone: UE k
    served through IRS w only (plus direct).

    d_U [N,K], d_I [N,W] [m].  Returns R [N,W,K] [bit/s]; with ``grad`` also dR/dd_U and
    dR/dd_I, both [N,W,K] (the rate of pair (w,k) depends on d_U[:,k] and d_I[:,w] only).
    """
    d_U = np.asarray(d_U, float)
    d_I = np.asarray(d_I, float)
    N, K = d_U.shape
    W = d_I.shape[1]
    R = np.empty((N, W, K))
    gU = np.empty((N, W, K))
    gI = np.empty((N, W, K))
    for w in range(W):
        for k in range(K):
            out = _pair_rate(g, d_U[:, k], d_I[:, w], w, k, grad)
            if grad:
                R[:, w, k], dd = out
                gU[:, w, k], gI[:, w, k] = dd[:, 0], dd[:, 1]
            else:
                R[:, w, k] = out
    return (R, gU, gI) if grad else R


def rate_paired(g: LinkGains, d_U, d_I, pair):
    """R-hat_{n, pair(k), k} [N,K] [bit/s]: each UE k through its one IRS ``pair[k]`` (the
    pairing of Algorithm 2), the entries of :func:`rate_matching` for those pairs only (the
    same arithmetic, so the same numbers, at 1/W of the cost).  d_U [N,K], d_I [N,W] [m]."""
    d_U = np.asarray(d_U, float)
    d_I = np.asarray(d_I, float)
    R = np.empty(d_U.shape)
    for k, w in enumerate(pair):
        R[:, k] = _pair_rate(g, d_U[:, k], d_I[:, int(w)], int(w), k, False)
    return R


def rate_no_irs(g: LinkGains, d_U, grad: bool = False):
    """No-IRS benchmark (Sec. V; eq. (19) with p_I = 0):
    R = B p_U log2(1 + gamma_U^2 d_U^{-alpha_U}).

    Evaluated through the same state sum with the direct link only.  d_U [N,K] [m].
    """
    d_U = np.asarray(d_U, float)
    N, K = d_U.shape
    R = np.empty((N, K))
    gU = np.empty((N, K))
    for k in range(K):
        out = expected_rate(
            d_U[:, k : k + 1], [g.p_U[k]], [g.eps_U], [g.zeta_U], [g.alpha_U], g.B, grad
        )
        if grad:
            R[:, k], dd = out
            gU[:, k] = dd[:, 0]
        else:
            R[:, k] = out
    return (R, gU) if grad else R


def segment_distances(sc, q):
    """The link distances of each segment n of q [(N+1) x 2] [m], its channel taken at q[n]
    (docs/design.md section 2): UAV-UE d_U [N,K] and UAV-IRS d_I [N,W] [m]."""
    from pipeline.model.channel import distances  # noqa: PLC0415 (same package)

    qn = np.asarray(q, float)[:-1]
    d_U = distances(qn, sc.q_U, sc.H_A, sc.H_U)
    d_I = distances(qn, np.asarray(sc.q_I, float).reshape(-1, 2), sc.H_A, sc.H_I)
    return d_U, d_I


def segment_rates(g: LinkGains, sc, q, technique: str, grad: bool = False):
    """Closed-form rates R-hat_nk of each segment n (eqs. (36)-(39)), with its channel taken at
    q[n] (docs/design.md section 2).

    ``q`` [(N+1) x 2] [m]: segments n = 0..N-1 use q[n].  Returns [N,K] [bit/s] for
    ``general`` and ``no_irs``, [N,W,K] for ``matching`` and ``low_complexity`` (one IRS per
    UE at a time).  With ``grad`` also the distance gradients of the wrapped function.
    """
    d_U, d_I = segment_distances(sc, q)
    if technique == "no_irs":
        return rate_no_irs(g, d_U, grad)
    if technique == "general":
        return rate_general(g, d_U, d_I, grad)
    if technique in ("matching", "low_complexity"):
        return rate_matching(g, d_U, d_I, grad)
    raise ValueError(f"unknown technique {technique!r}")


def segment_rates_paired(g: LinkGains, sc, q, pair):
    """:func:`segment_rates` of ``matching`` for the IRS pair[k] of each UE only: [N,K]
    [bit/s] at q[n] of the segments of q [(N+1) x 2] [m] (:func:`rate_paired`)."""
    d_U, d_I = segment_distances(sc, q)
    return rate_paired(g, d_U, d_I, pair)


#: the techniques whose data eta carries through one IRS at a time, at matching's rate
#: R-hat_nwk (Algorithm 2 and its optimised variant, solvers/lowcomplexity*.py)
PAIRED = ("low_complexity", "low_complexity_speed")


def carrier_technique(technique: str, eta) -> str:
    """The closed-form rate that counts a stored solution's data: the technique's own, except
    that the Algorithm 2 techniques (:data:`PAIRED`) count as ``low_complexity`` (the
    matching rate carried by eta), or without eta (W = 0: no IRS to pair) over the direct
    link only (``no_irs``)."""
    if technique in PAIRED:
        return "no_irs" if eta is None else "low_complexity"
    return technique


def delivered_mbit(sc, technique: str, q, tau, eta, gains=None, R_mbps=None) -> np.ndarray:
    """Data delivered to each UE [Mbit], the left side of eqs. (53)/(73): sum_n tau_nk
    R-hat_nk(q[n]) (general, no IRS) or sum_{n,w} eta_nwk R-hat_nwk(q[n]) (matching, low
    complexity).  ``R_mbps`` may pass the
    rates at q [Mbit/s] when the caller has them already."""
    if R_mbps is None:
        g = gains or link_gains(sc)
        if technique == "no_irs":
            g = g.without_irs()
        R_mbps = segment_rates(g, sc, q, technique) / 1e6
    R = R_mbps
    if technique in ("matching", "low_complexity"):
        return np.einsum("nwk,nwk->k", np.asarray(eta, float), R)
    return np.einsum("nk,nk->k", np.asarray(tau, float), R)
