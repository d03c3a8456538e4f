"""Open-path TSP (pipeline.solvers.tsp) against brute-force enumeration of all visiting orders.

Brute force is the definition of the optimum, so the exact solver must match its length to
rounding (1e-9 m on paths of a few hundred metres); the 2-opt heuristic can only be as long
or longer, and must be 2-opt optimal (no segment reversal shortens it).
"""

import itertools

import numpy as np
import pytest

from pipeline.solvers.tsp import open_path_order, path_length

LEN_ATOL_M = 1e-9  # rounding of sums of ~10 distances of ~100 m


def brute_force(start, pts, end) -> float:
    """Shortest open-path length [m] over all P! visiting orders (vectorized enumeration)."""
    P = len(pts)
    if P == 0:
        return float(np.linalg.norm(np.subtract(end, start)))
    perms = np.array(list(itertools.permutations(range(P))))
    nodes = np.vstack([start, pts, end])  # index 0 start, 1..P points, P+1 end
    D = np.linalg.norm(nodes[:, None] - nodes[None], axis=2)
    idx = np.hstack([np.zeros((len(perms), 1), int), perms + 1, np.full((len(perms), 1), P + 1)])
    return float(D[idx[:, :-1], idx[:, 1:]].sum(axis=1).min())


def random_instance(rng, P, coincident=False):
    start, end = rng.uniform(0, 100, 2), rng.uniform(0, 100, 2)
    pts = rng.uniform(0, 100, (P, 2))
    if coincident and P >= 2:
        # duplicates, a point on the start and one on the end
        pts[1] = pts[0]
        pts[-1] = end if P >= 3 else pts[-1]
        pts[P // 2] = start
    return start, pts, end


def is_permutation(order, P) -> bool:
    return sorted(order) == list(range(P))


@pytest.mark.parametrize("P", range(0, 9))
@pytest.mark.parametrize("coincident", [False, True])
def test_exact_matches_brute_force(P, coincident):
    rng = np.random.default_rng(1000 * P + coincident)
    for _ in range(6):
        start, pts, end = random_instance(rng, P, coincident)
        order = open_path_order(start, pts, end)
        assert is_permutation(order, P)
        assert path_length(start, pts, end, order) == pytest.approx(
            brute_force(start, pts, end), abs=LEN_ATOL_M
        )


@pytest.mark.parametrize("P", range(2, 9))
def test_heuristic_is_valid_and_two_opt_optimal(P):
    rng = np.random.default_rng(7 + P)
    for _ in range(6):
        start, pts, end = random_instance(rng, P, coincident=P % 2 == 0)
        order = open_path_order(start, pts, end, exact_up_to=0)  # force 2-opt
        assert is_permutation(order, P)
        L = path_length(start, pts, end, order)
        assert L >= brute_force(start, pts, end) - LEN_ATOL_M
        for i, j in itertools.combinations(range(P), 2):
            cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
            assert path_length(start, pts, end, cand) >= L - LEN_ATOL_M


def test_single_point_and_empty():
    assert open_path_order((0, 0), [(5.0, 5.0)], (1, 1)) == [0]
    assert open_path_order((0, 0), np.zeros((0, 2)), (1, 1)) == []
    assert path_length((0, 0), np.zeros((0, 2)), (3, 4), []) == pytest.approx(5.0)


def test_all_points_coincident():
    pts = np.full((5, 2), 3.0)
    order = open_path_order((0, 0), pts, (6, 6))
    assert is_permutation(order, 5)
    assert path_length((0, 0), pts, (6, 6), order) == pytest.approx(2 * np.hypot(3, 3))


def test_collinear_points_visited_in_line_order():
    # points on the segment start -> end: the straight line through them is the optimum
    pts = np.array([[70.0, 70.0], [10.0, 10.0], [40.0, 40.0]])
    assert open_path_order((0, 0), pts, (100, 100)) == [1, 2, 0]
    assert open_path_order((0, 0), pts, (100, 100), exact_up_to=0) == [1, 2, 0]


def test_heuristic_used_above_threshold_on_larger_instance():
    # K = 12 > default exact_up_to: must still return a 2-opt optimal permutation
    rng = np.random.default_rng(3)
    start, pts, end = random_instance(rng, 12)
    order = open_path_order(start, pts, end)
    assert is_permutation(order, 12)
    L = path_length(start, pts, end, order)
    for i, j in itertools.combinations(range(12), 2):
        cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
        assert path_length(start, pts, end, cand) >= L - LEN_ATOL_M
