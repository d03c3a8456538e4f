"""Paths around the no-fly zones (``solver.no_fly``) for the starts and the resampled points.

The cvxpy backend keeps a zone (x, y, r) [m] out of the trajectory by asking every waypoint
to be at least r_safe = sqrt(r^2 + (Delta_max / 2)^2) [m] from its centre
(config.no_fly_safe_radius; docs/design.md section 9): then a chord of length <= Delta_max
between two waypoints stays outside the circle of radius r.  That restriction is linearised
at each SCA iterate, so the iterate it starts from must meet it.  This module makes the
points that do not come out of a subproblem meet it:

- :func:`push_out` moves waypoints radially out to r_safe (the hover stops of the starts of
  solvers/initial.py when a zone covers a UE, and the resampled waypoints of
  solvers/refine.py, whose new chords may cut an old corner into a zone);
- :func:`route` replaces every leg of a polyline that passes within r_safe of a centre by the
  shortest path around the zones over the corners of polygons circumscribed about the
  circles (a visibility graph: each step clears every circle), so every point of the routed
  polyline is at least r_safe from every centre, and any discretization of it into chords
  <= Delta_max avoids the zones.

Zones that overlap may together enclose q_0, q_F or a UE; then no path exists and
:func:`route` raises :class:`NoRoute`.  The run refuses such a case before it writes
anything (runner.check_case).
"""
from __future__ import annotations

import numpy as np

from ..config import no_fly_safe_radius

#: the circle a leg is routed around: r_safe (1 + ROUTE_CLEARANCE), so that the polygons'
#: edges are beyond r_safe by more than rounding [-]
ROUTE_CLEARANCE = 1e-6
#: a waypoint pushed out lands at r_safe (1 + PUSH_CLEARANCE): beyond the circle that
#: :func:`route` goes around, so that a pushed stop can be reached [-]
PUSH_CLEARANCE = 2e-6
#: rounds of pushing (a push out of one zone can enter another) [-]
MAX_ROUNDS = 16
#: sides of the polygon circumscribed about each zone's circle whose corners a detour goes
#: through: its corners are 1 / cos(pi / 32) - 1 = 0.5 % beyond the circle [-]
SIDES = 32


class NoRoute(ValueError):
    """No polyline around the zones was found (zones enclosing a point of the path)."""


def _circles(zones, Delta_max: float, clearance: float):
    return [(np.array([x, y], float), no_fly_safe_radius(r, Delta_max) * (1.0 + clearance))
            for x, y, r in zones]


def push_out(q, zones, Delta_max: float) -> np.ndarray:
    """The waypoints q [P x 2] [m], each within r_safe of a zone's centre moved radially out to
    r_safe (1 + :data:`PUSH_CLEARANCE`); a waypoint at a centre moves towards +x.  Zones
    (x, y, r) [m], Delta_max [m].  Raises :class:`NoRoute` if after :data:`MAX_ROUNDS` rounds a
    waypoint is still inside a zone's r_safe (overlapping zones)."""
    q = np.array(q, float)
    circles = _circles(zones, Delta_max, PUSH_CLEARANCE)
    for _ in range(MAX_ROUNDS):
        moved = False
        for c, R in circles:
            d = q - c
            dist = np.linalg.norm(d, axis=1)
            inside = dist < R / (1.0 + PUSH_CLEARANCE)
            if inside.any():
                d[inside & (dist == 0.0)] = (1.0, 0.0)
                dist = np.linalg.norm(d, axis=1)
                q[inside] = c + d[inside] * (R / dist[inside])[:, None]
                moved = True
        if not moved:
            return q
    raise NoRoute("a waypoint stays within r_safe of a no-fly zone: zones that overlap "
                  "enclose it")


def _visible(P, Q, centres, radii) -> np.ndarray:
    """[len(P) x len(Q)] whether the segment P_i -> Q_j [m] stays at least R (1 - 1e-9) from
    every circle's centre (centres [Z x 2] [m], radii R [Z] [m])."""
    P, Q = np.asarray(P, float)[:, None, :], np.asarray(Q, float)[None, :, :]
    d = Q - P
    L2 = np.einsum("ijk,ijk->ij", d, d)
    ok = np.ones(L2.shape, bool)
    for c, R in zip(centres, radii):
        t = np.einsum("ijk,ijk->ij", c - P, d) / np.where(L2 > 0, L2, 1.0)
        t = np.clip(t, 0.0, 1.0)
        gap = np.linalg.norm(P + t[..., None] * d - c, axis=2)
        ok &= gap >= R * (1.0 - 1e-9)
    return ok


def route(waypoints, zones, Delta_max: float):
    """A polyline through ``waypoints`` [P x 2] [m] (in order, each at least r_safe from every
    centre) whose every point is at least r_safe from every zone's centre (x, y, r) [m]:
    each leg that passes nearer is replaced by the shortest path from its start to its end
    over the corners of the polygons circumscribed about the circles (:data:`SIDES` sides
    each; corners inside another zone's circle left out), every step of which clears every
    circle (Dijkstra on that visibility graph).  Returns the polyline [P' x 2] and, for each
    waypoint, its row in it [P].  Raises :class:`NoRoute` when a leg's end cannot be reached
    (zones that together enclose one of its ends)."""
    from scipy.sparse.csgraph import dijkstra

    wp = np.asarray(waypoints, float)
    circles = _circles(zones, Delta_max, ROUTE_CLEARANCE)
    centres = np.array([c for c, _ in circles]).reshape(-1, 2)
    radii = np.array([R for _, R in circles])
    angles = 2.0 * np.pi * np.arange(SIDES) / SIDES
    ring = np.column_stack([np.cos(angles), np.sin(angles)]) / np.cos(np.pi / SIDES)
    corners = np.vstack([c + R * ring for c, R in circles]) if circles else np.zeros((0, 2))
    inside = np.zeros(len(corners), bool)
    for c, R in circles:
        inside |= np.linalg.norm(corners - c, axis=1) < R * (1.0 - 1e-9)
    corners = corners[~inside]
    among = _visible(corners, corners, centres, radii)
    out, rows = [wp[0]], [0]
    for a, b in zip(wp[:-1], wp[1:]):
        if not _visible(a[None], b[None], centres, radii)[0, 0]:
            ends = np.vstack([a, b])
            nodes = np.vstack([ends, corners])
            seen = np.zeros((len(nodes), len(nodes)), bool)
            seen[2:, 2:] = among
            to_ends = _visible(ends, nodes, centres, radii)
            seen[:2, :], seen[:, :2] = to_ends, to_ends.T
            np.fill_diagonal(seen, False)
            dist = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
            length, pred = dijkstra(np.where(seen, np.maximum(dist, 1e-300), 0.0),
                                    indices=0, return_predecessors=True)
            if not np.isfinite(length[1]):
                raise NoRoute("no path around the zones reaches the next point of the path "
                              f"from {[round(float(v), 6) for v in a]}: zones that overlap "
                              "enclose q_0, q_F or a UE")
            via, j = [], int(pred[1])
            while j > 0:
                via.append(nodes[j])
                j = int(pred[j])
            out.extend(via[::-1])
        out.append(b)
        rows.append(len(out) - 1)
    return np.array(out), np.array(rows)
