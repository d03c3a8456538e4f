"""Measure the low complexity technique (Algorithm 2) on the default scenario.

Prints, for each per-UE data constraint Q and each moving-time rule (SolverOptions
.moving_share), the energy, whether the toy trajectory was the solution, f_k, the hover times
and the number of segments, then the median wall time of a whole solve (K = 3, W = 4).

    /work/venv/bin/python scripts/bench_lowcomplexity.py [--repeat 20]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from pipeline.config import Scenario, SolverOptions
from pipeline.solvers.lowcomplexity import plan, solve

Q_MBIT = (1e-3, 1.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="timed solves per rule [-]")
    args = ap.parse_args()
    sc = Scenario()
    print(f"default scenario: K = {sc.K}, W = {sc.W}")
    print(f"{'Q [Mbit]':>9} {'rule':>9} {'E [J]':>10} {'toy':>4} {'N':>4}  f_k / hover_k [s]")
    E = {}
    for Q in Q_MBIT:
        for rule in ("equal", "best_rate"):
            opts = SolverOptions(moving_share=rule)
            res = list(solve(sc, [Q] * sc.K, opts))[-1]
            p = plan(sc, [Q] * sc.K, opts)
            E[Q, rule] = res.energy_j
            assert res.feasible, res.residuals
            print(f"{Q:9g} {rule:>9} {res.energy_j:10.2f} {str(p.toy)[0]:>4} {res.T_s.size:4d}  "
                  f"{np.array2string(p.f, precision=3)} / {np.array2string(p.hover_s, precision=2)}")
    better = [Q for Q in Q_MBIT if E[Q, "best_rate"] < E[Q, "equal"]]
    print(f"best_rate lower at Q = {better}; never higher: "
          f"{all(E[Q, 'best_rate'] <= E[Q, 'equal'] for Q in Q_MBIT)}")
    for rule in ("equal", "best_rate"):
        t = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            list(solve(sc, [300.0] * sc.K, SolverOptions(moving_share=rule)))
            t.append(time.perf_counter() - t0)
        print(f"wall time, Q = 300 Mbit, {rule}: median {statistics.median(t) * 1e3:.1f} ms, "
              f"max {max(t) * 1e3:.1f} ms over {args.repeat} solves")


if __name__ == "__main__":
    main()
