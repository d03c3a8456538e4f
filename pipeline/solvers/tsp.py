"""Open-path travelling salesman with fixed start and end (used by the SCA initial point and
Algorithm 2): visit every point once on the shortest path start -> points -> end."""

from __future__ import annotations

import itertools

import numpy as np


def _length(order, start, pts, end) -> float:
    path = np.vstack([start, pts[list(order)], end]) if len(order) else np.vstack([start, end])
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def open_path_order(start, points, end, exact_up_to: int = 10) -> list[int]:
    """Visiting order (indices into ``points`` [P x 2]) of the shortest open path [m].

    Exact by Held-Karp dynamic programming for P <= ``exact_up_to`` (O(2^P P^2)); above it a
    nearest-neighbour tour improved by 2-opt until no move shortens it (a heuristic).
    """
    start = np.asarray(start, float)
    end = np.asarray(end, float)
    pts = np.asarray(points, float).reshape(-1, 2)
    P = pts.shape[0]
    if P <= 1:
        return list(range(P))
    D = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    ds = np.linalg.norm(pts - start, axis=1)
    de = np.linalg.norm(pts - end, axis=1)
    if P <= exact_up_to:
        return _held_karp(D, ds, de)
    return _two_opt(_nearest_neighbour(D, ds), start, pts, end)


def _held_karp(D, ds, de) -> list[int]:
    P = D.shape[0]
    full = (1 << P) - 1
    cost = np.full((1 << P, P), np.inf)
    parent = np.full((1 << P, P), -1, dtype=int)
    for j in range(P):
        cost[1 << j, j] = ds[j]
    for mask in range(1, 1 << P):
        for j in range(P):
            c = cost[mask, j]
            if not (mask >> j) & 1 or not np.isfinite(c):
                continue
            for k in range(P):
                if (mask >> k) & 1:
                    continue
                nm = mask | (1 << k)
                if c + D[j, k] < cost[nm, k] - 1e-12:
                    cost[nm, k] = c + D[j, k]
                    parent[nm, k] = j
    last = int(np.argmin(cost[full] + de))
    order, mask = [], full
    while last != -1:
        order.append(last)
        prev = parent[mask, last]
        mask &= ~(1 << last)
        last = int(prev)
    return order[::-1]


def _nearest_neighbour(D, ds) -> list[int]:
    P = D.shape[0]
    cur = int(np.argmin(ds))
    order, left = [cur], set(range(P)) - {cur}
    while left:
        cur = min(left, key=lambda j: D[order[-1], j])
        order.append(cur)
        left.discard(cur)
    return order


def _two_opt(order, start, pts, end) -> list[int]:
    best = list(order)
    best_len = _length(best, start, pts, end)
    improved = True
    while improved:
        improved = False
        for i, j in itertools.combinations(range(len(best)), 2):
            cand = best[:i] + best[i : j + 1][::-1] + best[j + 1 :]
            L = _length(cand, start, pts, end)
            if L < best_len - 1e-12:
                best, best_len, improved = cand, L, True
    return best


def path_length(start, points, end, order) -> float:
    """Length [m] of the open path start -> points[order] -> end."""
    return _length(
        order,
        np.asarray(start, float),
        np.asarray(points, float).reshape(-1, 2),
        np.asarray(end, float),
    )
