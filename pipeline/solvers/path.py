"""The path discretization of Algorithm 1's initial point and of Algorithm 2: a polyline
split into straight segments of at most Delta_max [m], the bound on every segment length
Delta_n <= min{Delta_max, V_max T_n} of (P1)."""

from __future__ import annotations

import numpy as np


def discretize_path(waypoints, Delta_max: float, headroom: float = 0.0, segments=None):
    """Split a polyline [P x 2] [m] into straight segments of equal length within each leg:
    the path discretization of Algorithm 1's initial point and of Algorithm 2.

    A leg of length L gets ceil((1 + headroom) L / Delta_max) segments: the smallest count
    keeping segments <= Delta_max, times (1 + headroom) so that the SCA can bend and lengthen
    the trajectory without exceeding Delta_max (Algorithm 2 uses headroom 0).  A zero-length
    leg adds no segment.  Each waypoint is copied exactly (not a + (b - a)), so a hover
    segment inserted at it has length 0 and the path ends at q_F to the bit.  Returns the
    points [(N+1) x 2] and, for each waypoint, its row in them [P].

    ``segments``: a given total N instead, shared by the legs in proportion to their lengths
    (at least one per leg of nonzero length, largest remainders first); used only if no
    segment then exceeds Delta_max, else the rule above applies.
    """
    wp = np.asarray(waypoints, float)
    L_leg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    counts = [
        max(1, int(np.ceil((1.0 + headroom) * L / Delta_max - 1e-9))) if L > 0 else 0 for L in L_leg
    ]
    if segments is not None and L_leg.sum() > 0:
        share = segments * L_leg / L_leg.sum()
        given = np.where(L_leg > 0, np.maximum(np.floor(share), 1), 0).astype(int)
        for i in np.argsort(-(share - np.floor(share)))[: max(segments - given.sum(), 0)]:
            given[i] += 1 if L_leg[i] > 0 else 0
        if given.sum() == segments and np.all(L_leg <= given * Delta_max):
            counts = list(given)
    pts = [wp[:1]]
    at = [0]
    for (a, b), n in zip(zip(wp[:-1], wp[1:], strict=True), counts, strict=True):
        if n:
            leg = a + (b - a) * (np.arange(1, n + 1) / n)[:, None]
            leg[-1] = b
            pts.append(leg)
        at.append(at[-1] + n)
    return np.vstack(pts), np.array(at)
