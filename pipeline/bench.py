"""``python -m pipeline bench``: per-iteration cost of the SCA stages at the paper's scale.

Runs each SCA technique once on the default scenario (N ~ 330, K = 3, W = 4) at one data
constraint and prints N, K, W, iterations, the median build / Clarabel solve / whole
iteration times and the overhead fraction 1 - (sum of Clarabel solve times) / (wall time of
the case, from the initial point to the Result).  Measured figures only: no assertions.
"""
from __future__ import annotations

import json
import time

import numpy as np

from .config import Scenario, SolverOptions
from .stage import Iterate, Result

BENCH_Q_MBIT = 100.0  # per-UE data constraint of the benchmark case [Mbit]


def bench_technique(technique: str, sc: Scenario, Q_mbit: float, options: SolverOptions) -> dict:
    from .solvers import stage

    t0 = time.perf_counter()
    its, stamps, res = [], [], None
    for rec in stage(technique, sc, np.full(sc.K, Q_mbit), options):
        stamps.append(time.perf_counter())
        if isinstance(rec, Iterate):
            its.append(rec)
        elif isinstance(rec, Result):
            res = rec
    wall = time.perf_counter() - t0
    per_iter = np.diff([t0] + stamps[: len(its)])[1:]  # iteration l: from yield l-1 to yield l
    solve = np.array([it.solve_time_s for it in its[1:]]) if len(its) > 1 else np.zeros(1)
    build = np.array([it.build_time_s for it in its[1:]]) if len(its) > 1 else np.zeros(1)
    return {
        "technique": technique,
        "N": int(res.T_s.shape[0]),
        "K": sc.K,
        "W": sc.W,
        "iterations": int(res.iterations),
        "build_s_median": float(np.median(build)),
        "solve_s_median": float(np.median(solve)),
        "iter_s_median": float(np.median(per_iter)) if per_iter.size else 0.0,
        "overhead_fraction": float(1.0 - solve.sum() / wall),
        "wall_s": wall,
        "energy_j": float(res.energy_j),
        "feasible": bool(res.feasible),
    }


def main(as_json: bool = False, techniques=("no_irs", "general", "matching")) -> int:
    sc, options = Scenario(), SolverOptions()
    rows = [bench_technique(t, sc, BENCH_Q_MBIT, options) for t in techniques]
    if as_json:
        keys = ("technique", "N", "K", "W", "iterations", "build_s_median", "solve_s_median",
                "iter_s_median", "overhead_fraction")
        print(json.dumps([{k: r[k] for k in keys} for r in rows], indent=2))
        return 0
    print(f"SCA benchmark: default scenario, Q = {BENCH_Q_MBIT:g} Mbit per UE")
    head = (f"{'technique':<10} {'N':>4} {'K':>2} {'W':>2} {'iter':>5} {'build_s':>9} "
            f"{'solve_s':>9} {'iter_s':>9} {'overhead':>9} {'wall_s':>8} {'E [J]':>10}")
    print(head)
    for r in rows:
        print(f"{r['technique']:<10} {r['N']:>4} {r['K']:>2} {r['W']:>2} {r['iterations']:>5} "
              f"{r['build_s_median']:>9.4f} {r['solve_s_median']:>9.4f} {r['iter_s_median']:>9.4f} "
              f"{r['overhead_fraction']:>9.3f} {r['wall_s']:>8.2f} {r['energy_j']:>10.2f}")
    return 0
