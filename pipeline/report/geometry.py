"""Distances of an archived trajectory (pure numpy); speeds come from the model
(:func:`pipeline.model.power.speeds` with ``idle=nan`` for plotting).

``q`` is the path [(N+1) x 2] [m] of a Result.
"""

from __future__ import annotations

import numpy as np


def distance_to_points(q, points) -> np.ndarray:
    """[K] smallest horizontal distance from the path q to each point [m] (vertices of q)."""
    q = np.asarray(q, float)
    p = np.asarray(points, float).reshape(-1, 2)
    return np.min(np.linalg.norm(q[:, None, :] - p[None, :, :], axis=2), axis=0)


def hausdorff(a, b) -> float:
    """Symmetric Hausdorff distance between the vertex sets of two paths [m]."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def distance_from_line(q, p0, p1) -> np.ndarray:
    """Distance of each vertex of q from the straight segment p0 -> p1 [m]."""
    q = np.asarray(q, float)
    p0 = np.asarray(p0, float)
    d = np.asarray(p1, float) - p0
    t = np.clip(((q - p0) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(q - (p0 + t[:, None] * d), axis=1)
