"""Paths around the no-fly zones (``solver.no_fly``) for the starts and the resampled points.

The cvxpy backend keeps a zone (x, y, r) [m] out of the trajectory by asking every waypoint
to be at least r_safe = sqrt(r^2 + (Delta_max / 2)^2) [m] from its centre
(model/nofly.no_fly_safe_radius; docs/design.md section 9): then a chord of length <= Delta_max
between two waypoints stays outside the circle of radius r.  That restriction is linearised
at each SCA iterate, so the iterate it starts from must meet it.  This module makes the
points that do not come out of a subproblem meet it.  One definition of "outside" holds
throughout, the one study/values.check_no_fly applies to q_0 and q_F: at least r_safe from the
centre (to :data:`RTOL` relative).

- :func:`push_out` moves a waypoint that is nearer to the nearest point outside every
  zone's r_safe circle from which a path leads away (the radial projection onto one circle,
  or, where zones overlap, a point where two circles cross or a corner of the detour's
  polygons); used for the hover stops of the starts of
  solvers/initial.py when a zone covers a UE, and for the resampled waypoints of
  solvers/refine.py, whose new chords may cut an old corner into a zone;
- :func:`route` replaces every leg of a polyline that passes within r_safe of a centre by the
  shortest path around the zones over the corners of polygons circumscribed about the
  circles (a visibility graph: each step clears every circle), so every point of the routed
  polyline is at least r_safe from every centre, and any discretization of it into chords
  <= Delta_max avoids the zones.

Zones may together enclose q_0, q_F or a UE, or leave gaps between them narrower than the
polygons' corners can pass; then :func:`route` raises :class:`NoRoute` naming the point, and
the run refuses the case before it writes anything (runner.check_case).
"""

from __future__ import annotations

import numpy as np

from pipeline.model.nofly import no_fly_safe_radius

#: a point at least r_safe (1 - RTOL) from a centre is outside that zone [-]
RTOL = 1e-9
#: a pushed waypoint and the polygons' edges lie at r_safe (1 + CLEARANCE): beyond the circle
#: by more than rounding [-]
CLEARANCE = 1e-6
#: sides of the polygon circumscribed about each zone's circle whose corners a detour goes
#: through: its corners are 1 / cos(pi / 32) - 1 = 0.5 % beyond the circle [-]
SIDES = 32


class NoRoute(ValueError):
    """No polyline around the zones was found (zones enclosing a point of the path, or gaps
    between them too narrow for the detour's polygons)."""


def _circles(zones, Delta_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres [Z x 2] [m] and r_safe [Z] [m] of the zones (x, y, r) [m]."""
    centres = np.array([(x, y) for x, y, _ in zones], float).reshape(-1, 2)
    radii = np.array([no_fly_safe_radius(r, Delta_max) for _, _, r in zones], float)
    return centres, radii


def outside(q, zones, Delta_max: float) -> np.ndarray:
    """[len(q)] whether each waypoint [m] is outside every zone (x, y, r) [m]: at least its
    r_safe from the centre, to :data:`RTOL` (the one definition of outside)."""
    return _outside(q, *_circles(zones, Delta_max))


def _outside(p, centres, radii) -> np.ndarray:
    """[len(p)] whether each point [m] is outside every circle (to :data:`RTOL`)."""
    p = np.asarray(p, float).reshape(-1, 2)
    if not len(radii):
        return np.ones(len(p), bool)
    d = np.linalg.norm(p[:, None, :] - centres[None, :, :], axis=2)
    return np.all(d >= radii * (1.0 - RTOL), axis=1)


def _crossings(centres, radii) -> np.ndarray:
    """The points where two circles cross, moved :data:`CLEARANCE` off both [P x 2] [m]."""
    pts = []
    for i in range(len(radii)):
        for j in range(i + 1, len(radii)):
            c1, c2, R1, R2 = centres[i], centres[j], radii[i], radii[j]
            d = float(np.linalg.norm(c2 - c1))
            if d == 0.0 or d >= R1 + R2 or d <= abs(R1 - R2):
                continue
            a = (R1**2 - R2**2 + d**2) / (2.0 * d)
            h = float(np.sqrt(max(R1**2 - a**2, 0.0)))
            u = (c2 - c1) / d
            perp = np.array([-u[1], u[0]])
            mid = c1 + a * u
            for s in (1.0, -1.0):  # away from the line of centres: away from both
                pts.append(mid + s * perp * (h + CLEARANCE * max(R1, R2)))
    return np.array(pts).reshape(-1, 2)


def push_out(q, zones, Delta_max: float) -> np.ndarray:
    """The waypoints q [P x 2] [m], each within r_safe of a zone's centre (zones (x, y, r)
    [m], Delta_max [m]) moved to the nearest point outside every circle from which a path
    around the zones leads away (:meth:`_Graph.leaves`): among its radial projections onto
    the circles at r_safe (1 + :data:`CLEARANCE`) (a waypoint at a centre moves towards +x),
    the points where two circles cross, and the corners of the detour's polygons.  Raises
    :class:`NoRoute` if there is none (zones that enclose the waypoint)."""
    q = np.array(q, float)
    centres, radii = _circles(zones, Delta_max)
    bad = ~_outside(q, centres, radii)
    if not bad.any():
        return q
    graph = _graph(zones, Delta_max)
    fixed = np.vstack([_crossings(centres, radii), graph.corners[graph.open]])
    for n in np.flatnonzero(bad):
        d = q[n] - centres
        dist = np.linalg.norm(d, axis=1)
        d[dist == 0.0] = (1.0, 0.0)
        dist = np.linalg.norm(d, axis=1)
        radial = centres + d * (radii * (1.0 + CLEARANCE) / dist)[:, None]
        cand = np.vstack([radial, fixed])
        cand = cand[_outside(cand, centres, radii)]
        cand = cand[np.argsort(np.linalg.norm(cand - q[n], axis=1))]
        ok = graph.leaves(cand)
        if not ok.any():
            raise NoRoute(
                f"the point {[round(float(v), 6) for v in q[n]]} has no point outside "
                f"every zone's r_safe near it from which a path leads away"
            )
        q[n] = cand[np.argmax(ok)]  # the nearest that leads away
    return q


def _visible(P, Q, centres, radii) -> np.ndarray:
    """[len(P) x len(Q)] whether the segment P_i -> Q_j [m] stays at least r_safe (1 -
    :data:`RTOL`) from every circle's centre (centres [Z x 2] [m], r_safe [Z] [m])."""
    P, Q = np.asarray(P, float)[:, None, :], np.asarray(Q, float)[None, :, :]
    d = Q - P
    L2 = np.einsum("ijk,ijk->ij", d, d)
    ok = np.ones(L2.shape, bool)
    for c, R in zip(centres, radii, strict=True):
        t = np.einsum("ijk,ijk->ij", c - P, d) / np.where(L2 > 0, L2, 1.0)
        t = np.clip(t, 0.0, 1.0)
        gap = np.linalg.norm(P + t[..., None] * d - c, axis=2)
        ok &= gap >= R * (1.0 - RTOL)
    return ok


def _graph(zones, Delta_max: float) -> "_Graph":
    """The :class:`_Graph` of ``zones`` at ``Delta_max`` [m], built once per set of zones
    (a start's stops and legs, the run's check and each case's start share it)."""
    key = (tuple(tuple(float(c) for c in z) for z in zones), float(Delta_max))
    if key not in _GRAPHS:
        if len(_GRAPHS) >= 64:
            _GRAPHS.clear()
        _GRAPHS[key] = _Graph(*_circles(zones, Delta_max))
    return _GRAPHS[key]


_GRAPHS: dict = {}


class _Graph:
    """The corners of the polygons circumscribed about the r_safe (1 + :data:`CLEARANCE`)
    circles (:data:`SIDES` each; those inside another circle left out) and which pairs see
    each other: computed once per set of zones."""

    def __init__(self, centres, radii):
        self.centres, self.radii = centres, radii
        angles = 2.0 * np.pi * np.arange(SIDES) / SIDES
        ring = np.column_stack([np.cos(angles), np.sin(angles)]) / np.cos(np.pi / SIDES)
        corners = np.vstack(
            [c + R * (1.0 + CLEARANCE) * ring for c, R in zip(centres, radii, strict=True)]
        )
        self.corners = corners[_outside(corners, centres, radii)]
        self.among = _visible(self.corners, self.corners, centres, radii)
        # a point far outside every zone: whoever reaches it is not enclosed
        span = float(np.max(np.abs(centres)) + 4.0 * np.max(radii))
        self.far = np.array([[3.0 * span + 1.0, 0.5 * span]])
        self.open = self._reachable_from_far()

    def _reachable_from_far(self) -> np.ndarray:
        """[corners] whether a path over the corners leads from the corner to :attr:`far`."""
        from scipy.sparse.csgraph import connected_components

        n = len(self.corners)
        seen = np.zeros((n + 1, n + 1), bool)
        seen[1:, 1:] = self.among
        self._far_sees = _visible(self.far, self.corners, self.centres, self.radii)[0]
        seen[0, 1:] = seen[1:, 0] = self._far_sees
        np.fill_diagonal(seen, False)
        _, label = connected_components(seen, directed=False)
        return label[1:] == label[0]

    def leaves(self, points) -> np.ndarray:
        """[len(points)] whether a path around the zones leads from each point [m] away (to
        :attr:`far`): it sees far or a corner from which one does."""
        points = np.asarray(points, float).reshape(-1, 2)
        if not len(points):
            return np.zeros(0, bool)
        targets = np.vstack([self.far, self.corners[self.open]])
        seen = _visible(points, targets, self.centres, self.radii)  # [len(points), targets]
        # numpy's stubs type any(axis=...) as a scalar or an array (they do not know the
        # rank); of this 2-D array it is an array
        return seen.any(axis=1)  # type: ignore[return-value]

    def path(self, a, b):
        """The corners of the shortest path a -> b [m], or None if b cannot be reached."""
        from scipy.sparse.csgraph import dijkstra

        ends = np.vstack([a, b])
        nodes = np.vstack([ends, self.corners, self.far])  # far: around the whole group
        seen = np.zeros((len(nodes), len(nodes)), bool)
        seen[2:-1, 2:-1] = self.among
        seen[-1, 2:-1] = seen[2:-1, -1] = self._far_sees
        to_ends = _visible(ends, nodes, self.centres, self.radii)
        seen[:2, :], seen[:, :2] = to_ends, to_ends.T
        np.fill_diagonal(seen, False)
        dist = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
        length, pred = dijkstra(
            np.where(seen, np.maximum(dist, 1e-300), 0.0), indices=0, return_predecessors=True
        )
        if not np.isfinite(length[1]):
            return None
        via, j = [], int(pred[1])
        while j > 0:
            via.append(nodes[j])
            j = int(pred[j])
        return via[::-1]


def route(waypoints, zones, Delta_max: float, names=None):
    """A polyline through ``waypoints`` [P x 2] [m] (in order, each outside every zone's
    r_safe: :func:`push_out`) whose every point is at least r_safe from every zone's centre
    (x, y, r) [m]: each leg that passes nearer is replaced by the shortest path from its
    start to its end over the corners of the polygons circumscribed about the circles
    (:data:`SIDES` sides each; corners inside another zone's circle left out), every step of
    which clears every circle (Dijkstra on that visibility graph).  Returns the polyline
    [P' x 2] and, for each waypoint, its row in it [P].  Raises :class:`NoRoute` naming the
    waypoint (``names``: one per waypoint, e.g. "q_0", "UE 2") that cannot be reached or
    left (zones that together enclose it, or gaps too narrow)."""
    wp = np.asarray(waypoints, float)
    names = list(names) if names is not None else [f"waypoint {i}" for i in range(len(wp))]
    centres, radii = _circles(zones, Delta_max)
    graph = None
    out, rows = [wp[0]], [0]
    for i in range(1, len(wp)):
        a, b = wp[i - 1], wp[i]
        if len(radii) and not _visible(a[None], b[None], centres, radii)[0, 0]:
            graph = graph or _graph(zones, Delta_max)
            via = graph.path(a, b)
            if via is None:
                stuck = i - 1 if graph.path(a, graph.far[0]) is None else i
                raise NoRoute(
                    f"no path around the zones reaches or leaves {names[stuck]} "
                    f"{[round(float(v), 6) for v in wp[stuck]]}: the zones enclose "
                    f"it, or leave gaps between them too narrow to fly through"
                )
            out.extend(via)
        out.append(b)
        rows.append(len(out) - 1)
    return np.array(out), np.array(rows)
