"""Extrapolation of the SCA point between iterations of Algorithm 1, with a monotone safeguard.

Late in the SCA of (P5)/(P7) the iterates crawl along one direction: E_tot falls by 1-3e-4
per iteration for tens of iterations (measured, default scenario, Q = 300 Mbit: general
needs 55 iterations to reach the paper's epsilon = 1e-4 and 400 do not reach 1e-6).  From
two consecutive points x_prev (the point l the subproblem was linearized at) and x_l (its
exact solution), :func:`extrapolate` tries x_l + beta (x_l - x_prev) for a few beta > 0,
makes each candidate feasible for the ORIGINAL problem (P1)/(P4)/(P6) by
:func:`pipeline.solvers.initial.with_data`, and
returns the one with the lowest E_tot if it is lower than E_tot(x_l).  The SCA verifies the
returned point like every iterate (solvers/feasibility.py) and linearizes the next subproblem
there; the stopping test stays the paper's, on the decrease achieved by an exact solve
(solvers/sca.py).  The path's move is shortened (:func:`_retract`) so that no segment grows
beyond Delta_max; with no-fly zones (``solver.no_fly``, cvxpy backend) a candidate with a
waypoint nearer to a centre than the restriction's r_safe is dropped, since the next
subproblem's restriction must hold at its linearization point (docs/design.md section 9).

The factor beta: the candidates are b in {2 beta, beta, beta / 2} (clipped to
[BETA_MIN, BETA_MAX], duplicates once).  After a success with b >= beta, the next beta is
2 b; after a success with b < beta, it is b; when no candidate is better, beta / 2.  A point
that sca.py then fails to verify leaves beta as it is.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.power import segment_lengths, trajectory_energy
from pipeline.solvers import detour
from pipeline.solvers.initial import Point, with_data

#: the factors tried first: beta doubles after an accepted extrapolation and halves after a
#: rejected one, within [BETA_MIN, BETA_MAX] [-]
BETA_START = 1.0
BETA_MIN = 0.25
BETA_MAX = 16.0
#: an extrapolated positive quantity (T, tau, eta) is kept at least this share of its value
#: at x_l, so that a time shrinking towards 0 is not extrapolated across it [-]
KEEP_SHARE = 0.5


def _step(a_prev, a, beta: float, positive: bool):
    x = a + beta * (a - a_prev)
    return np.maximum(x, KEEP_SHARE * a) if positive else x


def _retract(q, dq, limit, steps: int = 24):
    """q + g dq with the largest g in [0, 1] (bisection, ``steps`` halvings) for which every
    segment is at most ``limit`` [m] long: the set of such paths is convex and holds q, so the
    admissible g form an interval [0, g*].  The endpoints do not move (dq is 0 there)."""
    if np.all(segment_lengths(q + dq) <= limit):
        return q + dq
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if np.all(segment_lengths(q + mid * dq) <= limit):
            lo = mid
        else:
            hi = mid
    return q + lo * dq


def outside_no_fly(q, zones, Delta_max) -> bool:
    """Whether every waypoint of q is at least r_safe = sqrt(r^2 + (Delta_max / 2)^2) [m]
    from the centre of every zone (x, y, r) [m]: the restriction of the cvxpy backend's
    no-fly constraint holds at q (solvers/detour.outside, the one definition).  ``Delta_max``
    [m], or per segment [N] (the coarse phase of solvers/coarse.py; the largest counts)."""
    return bool(detour.outside(q, zones, float(np.max(Delta_max))).all())


def extrapolate(
    sc, technique: str, prev: Point, cur: Point, E_cur: float, Q_mbit, gains, beta: float, no_fly=()
):
    """The best of x_l + b (x_l - x_prev), b in {2 beta, beta, beta / 2}, after
    :func:`pipeline.solvers.initial.with_data` (and outside the ``no_fly`` zones' r_safe),
    when its E_tot [J] is below
    ``E_cur`` = E_tot(x_l).

    Returns (point or None, the beta to try next time).  Both points have the same N
    (solvers/sca._sca runs at one N)."""
    best, best_E, best_b = None, E_cur, None
    # no segment may grow beyond Delta_max, or beyond its length at x_l where that is
    # already above Delta_max by less than the verification's tolerance
    limit = np.maximum(sc.Delta_max, segment_lengths(cur.q))
    grid = (min(2.0 * beta, BETA_MAX), beta, max(0.5 * beta, BETA_MIN))
    for b in sorted(set(grid), reverse=True):
        q = _retract(cur.q, b * (cur.q - prev.q), limit)
        eta = None if cur.eta is None else _step(prev.eta, cur.eta, b, True)
        cand = with_data(
            sc,
            technique,
            Point(q, _step(prev.T, cur.T, b, True), _step(prev.tau, cur.tau, b, True), eta),
            Q_mbit,
            gains,
        )
        if not outside_no_fly(cand.q, no_fly, sc.Delta_max):
            continue
        E = trajectory_energy(cand.q, cand.T, cand.tau, sc)
        if E < best_E:
            best, best_E, best_b = cand, E, b
    if best is None:
        return None, max(0.5 * beta, BETA_MIN)
    assert best_b is not None  # set with best
    return best, min(2.0 * best_b, BETA_MAX) if best_b >= beta else best_b
