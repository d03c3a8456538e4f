"""Check a solution against the ORIGINAL problem (P1)/(P4)/(P6), not its convexification.

Residuals are "worst violation" numbers: <= 0 means satisfied.  Tolerances live here, in
one place, and are relative to the natural scale of each constraint.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.power import segment_lengths
from pipeline.model.rate import delivered_mbit

# Interior-point solutions satisfy constraints to ~1e-8 relative (Clarabel's default
# tol_feas); we accept violations up to 1e-6 of each constraint's scale.
RTOL = 1e-6
ATOL_M = 1e-6  # endpoint tolerance [m]; segment lengths get ATOL_M + RTOL * Delta_max


def no_fly_margin_m(q, zones) -> float:
    """How far the flown polyline q [(N+1) x 2] [m] enters the deepest no-fly zone
    (x, y, r) [m]: max over zones of r - (distance from the centre to the nearest point of
    any segment); <= 0 means the whole trajectory stays outside every zone [m]."""
    q = np.asarray(q, float)
    a, d = q[:-1], np.diff(q, axis=0)
    L2 = np.einsum("ni,ni->n", d, d)
    worst = -np.inf
    for x, y, r in zones:
        c = np.array([x, y])
        s = np.clip(np.einsum("ni,ni->n", c - a, d) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
        dist = np.linalg.norm(a + s[:, None] * d - c, axis=1)
        worst = max(worst, float(r - dist.min(initial=np.inf)))
    return worst


def verify(sc, technique: str, Q_mbit, q, T, tau, eta=None, gains=None, R_mbps=None, no_fly=()):
    """Return (feasible, residuals, data_mbit) of a solution of the original problem.

    Checks: q[1] = q_0, q[N+1] = q_F; Delta_n <= Delta_max (or Delta_max_n); Delta_n <= V_max T_n;
    T_n >= 0, tau >= 0; sum_k tau_nk <= T_n; for matching sum_w eta_nwk <= tau_nk, eta >= 0;
    data delivered >= Q_k per UE; with ``no_fly`` zones (x, y, r) [m] (``solver.no_fly``),
    every segment of the trajectory outside every zone.
    """
    q = np.asarray(q, float)
    T = np.asarray(T, float)
    tau = np.asarray(tau, float)
    Q = np.asarray(Q_mbit, float)
    D = segment_lengths(q)
    Tscale = max(float(T.max(initial=0.0)), 1e-9)
    # Delta_max is per segment [N] in the coarse phase of solvers/coarse.py, and so is the
    # length tolerance there
    L_tol = ATOL_M + RTOL * np.asarray(sc.Delta_max, float)
    res = {
        "start_m": float(np.linalg.norm(q[0] - np.asarray(sc.q_0))) - ATOL_M,
        "end_m": float(np.linalg.norm(q[-1] - np.asarray(sc.q_F))) - ATOL_M,
        "Delta_max_m": float((D - sc.Delta_max - L_tol).max(initial=-np.inf)),
        "V_max_m": float((D - sc.V_max * T - L_tol).max(initial=-np.inf)),
        "T_nonneg_s": float((-T).max(initial=-np.inf)) - RTOL * Tscale,
        "tau_nonneg_s": float((-tau).max(initial=-np.inf)) - RTOL * Tscale,
        "tdma_s": float((tau.sum(axis=1) - T).max(initial=-np.inf)) - RTOL * Tscale,
    }
    if technique in ("matching", "low_complexity"):
        eta = np.asarray(eta, float)
        res["eta_nonneg_s"] = float((-eta).max(initial=-np.inf)) - RTOL * Tscale
        res["matching_s"] = float((eta.sum(axis=1) - tau).max(initial=-np.inf)) - RTOL * Tscale
    if no_fly:
        res["no_fly_m"] = no_fly_margin_m(q, no_fly) - ATOL_M
    data = delivered_mbit(sc, technique, q, tau, eta, gains, R_mbps)
    res["data_mbit"] = float((Q - data).max(initial=-np.inf)) - RTOL * float(Q.max(initial=1.0))
    feasible = all(np.isfinite(v) and v <= 0.0 for v in res.values())
    return feasible, res, data
