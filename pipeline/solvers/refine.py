"""Discretization convergence of Algorithm 1: when the path budget binds, resample to 1.5 N.

The paper fixes Delta_max but never states N, and every segment is at most Delta_max long
(eq. (27) of (P1)), so the path of Algorithm 1 is at most N Delta_max long [m].  With
``solver.discretization = "converged"`` the SCA (solvers/sca.py) runs to convergence at the
initial N, then asks :func:`budget_binds`: when the path uses more than
:data:`BUDGET_SHARE` of N Delta_max, or a segment is at Delta_max, the path budget shapes the
result, and :func:`resample` maps the converged point to ceil(1.5 N) segments, from which the
SCA continues.  The refinement stops when the budget is slack and E_tot changed by less than
:data:`ENERGY_RTOL` since the previous refinement (discretization-converged), or when the
next N would exceed ``solver.N_max`` (``not_discretization_converged``,
:mod:`pipeline.study.outcomes`).

:func:`resample` keeps the point feasible for the original problem (P1)/(P4)/(P6): see its
docstring.  The SCA verifies every iterate after it like any other (solvers/feasibility.py).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.model.power import segment_lengths
from pipeline.solvers import detour
from pipeline.solvers.feasibility import delivered_mbit
from pipeline.solvers.initial import Point

#: the path budget binds when the path is longer than this share of N Delta_max [-]
BUDGET_SHARE = 0.9
#: ... or when a segment is this close to Delta_max (relative) [-]
AT_DELTA_MAX = 1e-3
#: discretization-converged: E_tot changed by less than this fraction between refinements [-]
ENERGY_RTOL = 1e-3
#: each refinement multiplies N by this factor [-]
GROWTH = 1.5
#: share of each resampled segment's time given to every UE (and IRS), so that every slack
#: A of the next SCA step is positive (as in the initial point: a zero slack stays zero) [-]
SHARE_ALL = 0.01
#: shortest duration of a resampled segment [s]: a segment with T = 0 could never grow again
#: (solvers/initial.py, T_HOVER_MIN); costs at most P(0) x 1e-3 s = 0.17 J per such segment
T_MIN_S = 1e-3


def budget_binds(q, Delta_max: float) -> bool:
    """Whether the path q [(N+1) x 2] [m] is shaped by its budget N Delta_max: longer than
    :data:`BUDGET_SHARE` N Delta_max, or with a segment within :data:`AT_DELTA_MAX` of
    Delta_max [m]."""
    D = segment_lengths(np.asarray(q, float))
    return bool(
        D.sum() > BUDGET_SHARE * D.size * Delta_max
        or D.max(initial=0.0) >= (1.0 - AT_DELTA_MAX) * Delta_max
    )


def next_N(N: int) -> int:
    """The number of segments after one refinement: ceil(1.5 N) [-]."""
    return int(math.ceil(GROWTH * N))


def _spread(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per-segment quantities [N x ...] (e.g. T_n [s]) on new segments whose ends are
    ``edges`` [M+1] in units of the old segment index: the integral of the piecewise
    constant function n -> values[n] over each new interval, so sums are kept exactly."""
    N = values.shape[0]
    flat = values.reshape(N, -1)
    cum = np.vstack([np.zeros((1, flat.shape[1])), np.cumsum(flat, axis=0)])
    at = np.column_stack(
        [np.interp(edges, np.arange(N + 1), cum[:, j]) for j in range(flat.shape[1])]
    )
    return np.diff(at, axis=0).reshape((len(edges) - 1,) + values.shape[1:])


def resample(sc, technique: str, p: Point, M: int, Q_mbit, gains, edges=None, no_fly=()) -> Point:
    """The point ``p`` on ``M`` > N segments, feasible for the original problem.

    Segment j of the new path covers the index interval [e_j, e_(j+1)] of the old one, with
    ``edges`` e [M+1] in units of the old segment index (default: e_j = j N / M; the coarse
    phase of solvers/coarse.py splits old segment n into s_n equal parts instead): q'[j] is
    the old path at index e_j (on the old segment's straight line), and T, tau, eta are the
    integrals of the old per-segment values over the interval.  Hence (triangle inequality)
    Delta'_j <= sum of the covered parts of the old segments, which keeps
    Delta'_j <= (N / M) Delta_max (<= Delta_max_n / s_n for the split) and
    Delta'_j <= V_max T'_j (eq. (27)), and the TDMA and matching sums stay within T'_j and
    tau'_j.  With ``no_fly`` zones (x, y, r) [m] a new chord may cut an old corner into a zone: the
    waypoints are then moved out to r_safe (solvers/detour.push_out; zones that overlap so that no
    waypoint position helps are left to the verification), and a segment made longer is flown
    slower, T'_j >= Delta'_j / V_max (eq. (27)); a moved segment longer than Delta_max is left to
    the verification that follows.  Then :data:`SHARE_ALL` of every segment's time goes to every UE
    (and IRS), T' is at least :data:`T_MIN_S`, and since the rate is evaluated at the new q'[j],
    every time is scaled by the smallest factor >= 1 that delivers ``Q_mbit`` [Mbit] per UE again
    (eq. (28); slower flight keeps eq. (27)).
    """
    q, T, tau = np.asarray(p.q, float), np.asarray(p.T, float), np.asarray(p.tau, float)
    N = T.size
    K = tau.shape[1]
    if edges is None:
        edges = np.arange(M + 1) * (N / M)
    edges = np.array(edges, float)
    edges[-1] = N
    n = np.minimum(np.floor(edges).astype(int), N - 1)
    frac = (edges - n)[:, None]
    q_new = q[n] + frac * (q[n + 1] - q[n])
    q_new[0], q_new[-1] = q[0], q[-1]
    if no_fly:
        try:
            q_new = detour.push_out(q_new, no_fly, float(np.max(sc.Delta_max)))
        except detour.NoRoute:
            pass  # the verification that follows says which constraint fails
    T_new = _spread(T, edges)
    tau_new = (1.0 - SHARE_ALL) * _spread(tau, edges) + SHARE_ALL * T_new[:, None] / K
    eta_new = None
    if p.eta is not None:
        W = p.eta.shape[1]
        eta_new = (1.0 - SHARE_ALL) * _spread(np.asarray(p.eta, float), edges) + SHARE_ALL * T_new[
            :, None, None
        ] / (K * W)
    T_new = np.maximum(T_new, T_MIN_S)
    if no_fly:
        T_new = np.maximum(T_new, segment_lengths(q_new) / sc.V_max)
    Q = np.asarray(Q_mbit, float)
    data = delivered_mbit(sc, technique, q_new, tau_new, eta_new, gains)
    scale = max(1.0, float(np.max(Q / np.maximum(data, 1e-300)))) * (1.0 + 1e-9)
    T_new, tau_new = T_new * scale, tau_new * scale
    if eta_new is not None:
        eta_new = eta_new * scale
    return Point(q_new, T_new, tau_new, eta_new)
