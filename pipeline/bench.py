"""``python -m pipeline bench``: per-iteration cost of the SCA stages at the paper's scale.

Runs each SCA technique once per backend (``solver.backend``: direct, then cvxpy) on the
default scenario (N ~ 330, K = 3, W = 4) at one data constraint and prints, side by side, N,
K, W, iterations, the first and the median build (cvxpy: formulate + compile) time, the
median solve time, the median whole-iteration wall time, the ratio of cvxpy's per-iteration
wall to direct's, and each backend's overhead fraction 1 - (sum of solve times) / (wall time
of the case, from the initial point to the Result).  Measured figures only: no assertions.
The issue's targets are printed beside them: direct >= 1.3x faster per iteration than
cvxpy, direct's overhead <= 3 %.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

BENCH_Q_MBIT = 100.0  # per-UE data constraint of the benchmark case [Mbit]


def bench_technique(technique: str, sc: Scenario, Q_mbit: float, options: SolverOptions) -> dict:
    from pipeline.solvers import lowcomplexity, sca, stage  # noqa: F401  (imports are not the case's)

    t0 = time.perf_counter()
    its, stamps, res = [], [], None
    for rec in stage(technique, sc, np.full(sc.K, Q_mbit), options):
        stamps.append(time.perf_counter())
        if isinstance(rec, Iterate):
            its.append(rec)
        elif isinstance(rec, Result):
            res = rec
    if res is None:
        raise RuntimeError(f"{technique}: the stage ended without a Result")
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
        "backend": options.backend,
        "build_s_first": float(build[0]),
        "build_s_median": float(np.median(build)),
        "solve_s_median": float(np.median(solve)),
        "iter_s_median": float(np.median(per_iter)) if per_iter.size else 0.0,
        "overhead_fraction": float(1.0 - solve.sum() / wall),
        "wall_s": wall,
        "energy_j": float(res.energy_j),
        "feasible": bool(res.feasible),
    }


#: the issue's targets, reported beside the measurements (never asserted)
TARGET_ITER_RATIO = 1.3  # cvxpy's per-iteration wall / direct's, at least
TARGET_OVERHEAD = 0.03  # direct's overhead fraction, at most


def main(
    as_json: bool = False,
    techniques=("no_irs", "general", "matching"),
    backends=("direct", "cvxpy"),
) -> int:
    import dataclasses

    sc, options = Scenario(), SolverOptions()
    rows = []
    for t in techniques:
        for b in backends:
            rows.append(
                bench_technique(t, sc, BENCH_Q_MBIT, dataclasses.replace(options, backend=b))
            )
            direct = next(r for r in rows if r["technique"] == t and r["backend"] == backends[0])
            rows[-1]["iter_ratio_vs_direct"] = (
                rows[-1]["iter_s_median"] / direct["iter_s_median"]
                if direct["iter_s_median"] > 0
                else float("nan")
            )
    if as_json:
        keys = (
            "technique",
            "backend",
            "N",
            "K",
            "W",
            "iterations",
            "build_s_first",
            "build_s_median",
            "solve_s_median",
            "iter_s_median",
            "iter_ratio_vs_direct",
            "overhead_fraction",
            "wall_s",
            "energy_j",
        )
        print(json.dumps([{k: r[k] for k in keys} for r in rows], indent=2))
        return 0
    print(
        f"SCA benchmark: default scenario, Q = {BENCH_Q_MBIT:g} Mbit per UE; targets: direct "
        f">= {TARGET_ITER_RATIO:g}x faster per iteration than cvxpy, direct overhead <= "
        f"{100 * TARGET_OVERHEAD:g} %"
    )
    head = (
        f"{'technique':<10} {'backend':<7} {'N':>4} {'K':>2} {'W':>2} {'iter':>5} "
        f"{'build1_s':>9} {'build_s':>9} {'solve_s':>9} {'iter_s':>9} {'ratio':>6} "
        f"{'overhead':>9} {'wall_s':>8} {'E [J]':>10}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['technique']:<10} {r['backend']:<7} {r['N']:>4} {r['K']:>2} {r['W']:>2} "
            f"{r['iterations']:>5} {r['build_s_first']:>9.4f} {r['build_s_median']:>9.4f} "
            f"{r['solve_s_median']:>9.4f} {r['iter_s_median']:>9.4f} "
            f"{r['iter_ratio_vs_direct']:>6.2f} {r['overhead_fraction']:>9.3f} "
            f"{r['wall_s']:>8.2f} {r['energy_j']:>10.2f}"
        )
    _print_fast_parts(sc, options)
    return 0


def _median_wall_s(fn, repeat: int) -> tuple[float, float]:
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return float(np.median(t)), float(np.max(t))


def _print_fast_parts(sc: Scenario, options: SolverOptions, repeat: int = 10) -> None:
    """Wall time of Algorithm 2 (target: < 1 s for K = 3) and of the Monte Carlo
    simulator per UAV position (target: well under 1 s at M = 500, 2000 draws)."""
    from pipeline.model.channel import los_probability
    from pipeline.model.montecarlo import monte_carlo_rate
    from pipeline.solvers import stage

    for Q in (BENCH_Q_MBIT, 3 * BENCH_Q_MBIT):
        med, worst = _median_wall_s(
            lambda Q=Q: list(stage("low_complexity", sc, np.full(sc.K, Q), options)), repeat
        )
        print(
            f"low complexity (Alg. 2), K = {sc.K}, W = {sc.W}, Q = {Q:g} Mbit: "
            f"median {med * 1e3:.1f} ms, max {worst * 1e3:.1f} ms over {repeat} solves"
        )
    sisu = Scenario(q_U=((250.0, 0.0),), q_I=((245.0, 0.0),))
    p_U = float(los_probability(sisu.theta_U, sisu.a_U, sisu.b_U))
    p_I = float(los_probability(sisu.theta_I, sisu.a_I, sisu.b_I))
    q = np.array([[100.0, 0.0]])
    monte_carlo_rate(sisu, q, p_U, p_I, draws=50)  # warm-up
    med, worst = _median_wall_s(lambda: monte_carlo_rate(sisu, q, p_U, p_I, draws=2000), repeat)
    print(
        f"Monte Carlo rate (Fig. 2), M = {sisu.M}, 2000 draws: median {med:.3f} s, "
        f"max {worst:.3f} s per UAV position"
    )
    bench_verifier(sc, options)


def bench_verifier(
    sc: Scenario, options: SolverOptions, flights: int = 1000, repeat: int = 3
) -> int:
    """Wall time of the delivery verifier (pipeline/model/delivery.py) on a plan of the paper's
    scale: the SCA initial point of general, matching and no IRS at Q = BENCH_Q_MBIT (the
    same N, K, W as a solved case; the verifier's work does not depend on the values), every
    LoS x blockage model, ``flights`` flights; median of ``repeat``.  The one-off pool of
    cascaded IRS amplitudes (once per process) is timed apart."""
    from pipeline.model.channel import link_gains
    from pipeline.model.delivery import BLOCKAGE_MODELS, LOS_MODELS, c_pool, verify_plan
    from pipeline.solvers.initial import initial_point

    t0 = time.perf_counter()
    c_pool(sc.M, sc.kappa_I, sc.kappa, 0)
    print(
        f"delivery verifier: pool of cascaded IRS amplitudes (once per process, M = {sc.M}): "
        f"{time.perf_counter() - t0:.2f} s"
    )
    Q = np.full(sc.K, BENCH_Q_MBIT)
    g = link_gains(sc)
    for t in ("general", "matching", "no_irs"):
        p = initial_point(sc, t, Q, options, g.without_irs() if t == "no_irs" else g)
        for los in LOS_MODELS:
            for bl in BLOCKAGE_MODELS:
                med, worst = _median_wall_s(
                    lambda t=t, p=p, los=los, bl=bl: verify_plan(
                        sc, t, p.q, p.tau, p.eta, Q, flights, los, bl, 10.0, 0
                    ),
                    repeat,
                )
                print(
                    f"delivery verifier, {t}, N = {p.T.shape[0]}, K = {sc.K}, W = {sc.W}, "
                    f"F = {flights}, {los}/{bl}: median {med:.3f} s, max {worst:.3f} s"
                )
    return 0


# ------------------------------------------------------------------ bench --studies

#: targets of run paper + report on the 2-core machine [s]
TARGET_EMPTY_S = 600.0
TARGET_FULL_S = 30.0


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in __import__("os").getloadavg()]
    except OSError:  # pragma: no cover
        return None


def _timed(cmd: list[str]) -> tuple[float, int, str]:
    """Run ``cmd``; returns (wall time [s], exit code, last lines of its output)."""
    import subprocess

    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = "\n".join((p.stdout + p.stderr).strip().splitlines()[-4:])
    return wall, p.returncode, tail


def bench_studies(out=None, jobs: int | None = None, as_json: bool = False) -> int:
    """Time ``python -m pipeline run paper`` then ``python -m pipeline report`` in a fresh
    artifact root ``out`` (default: a new temporary directory, removed afterwards): first from
    an empty cache, then again from the full cache.  Prints wall times [s] against the
    targets (empty <= 600 s, full <= 30 s), the load average before/after (other processes
    on the machine slow every figure down), and the slowest cases (wall and CPU time [s] from
    the ``run.json`` of each study).  Measured figures only: the exit code is 0 unless a
    command failed (1), whatever the times."""
    import json as _json
    import shutil
    import sys
    import tempfile
    from pathlib import Path

    tmp = None
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="pipeline-bench-"))
        out = tmp / "artifacts"
    out = Path(out)
    py = [sys.executable, "-m", "pipeline"]
    run_cmd = (
        py + ["run", "paper", "--out", str(out)] + ([] if jobs is None else ["--jobs", str(jobs)])
    )
    rep_cmd = py + ["report", "--out", str(out)]
    rows: list[dict[str, Any]] = []
    rc, slow = 0, []
    try:
        for cache in ("empty", "full"):
            load0 = _loadavg()
            t_run, rc_run, tail_run = _timed(run_cmd)
            t_rep, rc_rep, tail_rep = _timed(rep_cmd)
            rows.append(
                {
                    "cache": cache,
                    "run_paper_s": t_run,
                    "report_s": t_rep,
                    "total_s": t_run + t_rep,
                    "run_paper_rc": rc_run,
                    "report_rc": rc_rep,
                    "target_s": TARGET_EMPTY_S if cache == "empty" else TARGET_FULL_S,
                    "loadavg_before": load0,
                    "loadavg_after": _loadavg(),
                }
            )
            for name, code, tail in (("run paper", rc_run, tail_run), ("report", rc_rep, tail_rep)):
                if code != 0:
                    rc = 1
                    print(f"{name} ({cache} cache) exited {code}:\n{tail}", file=sys.stderr)
            if cache == "empty":
                cases = {}
                for log in sorted(out.glob("*/run.json")):
                    for c in _json.loads(log.read_text(encoding="utf-8")).get("cases", []):
                        if c.get("wall_time_s"):
                            cases[c["case_id"]] = c
                slow = sorted(cases.values(), key=lambda c: -c["wall_time_s"])
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    cpu_total = sum(c.get("cpu_time_s", 0.0) for c in slow)
    wall_total = sum(c["wall_time_s"] for c in slow)
    if as_json:
        print(
            _json.dumps(
                {
                    "command": " ".join(run_cmd[2:]) + " ; " + " ".join(rep_cmd[2:]),
                    "runs": rows,
                    "cases_computed": len(slow),
                    "case_wall_s_sum": wall_total,
                    "case_cpu_s_sum": cpu_total,
                    "slowest_cases": [
                        {
                            k: c.get(k)
                            for k in (
                                "technique",
                                "Q_mbit",
                                "case_id",
                                "wall_time_s",
                                "cpu_time_s",
                                "iterations",
                                "energy_j",
                            )
                        }
                        for c in slow[:8]
                    ],
                },
                indent=2,
            )
        )
        return rc
    print(f"run paper + report ({' '.join(run_cmd[2:])}; {' '.join(rep_cmd[2:])})")
    print(
        f"{'cache':<6} {'run paper [s]':>13} {'report [s]':>10} {'total [s]':>9} "
        f"{'target [s]':>10}  load avg before -> after"
    )
    for r in rows:
        ok = "ok" if r["total_s"] <= r["target_s"] else "OVER"
        print(
            f"{r['cache']:<6} {r['run_paper_s']:>13.1f} {r['report_s']:>10.1f} "
            f"{r['total_s']:>9.1f} "
            f"{r['target_s']:>10.0f} {ok:<4} {r['loadavg_before']} -> {r['loadavg_after']}"
        )
    print(
        f"{len(slow)} cases computed: {wall_total:.0f} s wall, "
        f"{cpu_total:.0f} s CPU summed over cases"
    )
    print(f"{'slowest cases':<28} {'wall [s]':>8} {'CPU [s]':>8} {'iter':>5} {'E [J]':>9}")
    for c in slow[:8]:
        q = f"Q={c['Q_mbit']:g}" if c["technique"] != "rate_curve" else ""
        e = f"{c['energy_j']:.1f}" if c.get("energy_j") is not None else "-"
        print(
            f"{c['technique'] + ' ' + q:<28} {c['wall_time_s']:>8.1f} "
            f"{c.get('cpu_time_s', 0.0):>8.1f} "
            f"{c.get('iterations') or 0:>5} {e:>9}"
        )
    return rc


# ------------------------------------------------------------------ bench --initial

#: the rule for the default of solver.initial: low_complexity becomes the default only if no
#: fig7 energy is worse than with paper by more than this fraction ...
INITIAL_MAX_WORSE = 1e-3
#: ... and the total SCA iterations drop by at least this fraction
INITIAL_MIN_ITER_DROP = 0.25


def bench_initial(study: str = "fig7", as_json: bool = False) -> int:
    """Every SCA case of ``study`` from both starts (``solver.initial`` = paper and
    low_complexity, the study's other settings unchanged), one after the other in this
    process: SCA iterations, wall time [s] and energy [J] per case, the totals, and the
    decision of the rule above.  Measured figures only: exit 0 whatever they are."""
    import dataclasses

    from pipeline.solvers import stage
    from pipeline.study.load import load_study

    st = load_study(study)
    rows = []
    for technique in st.techniques:
        if technique == "low_complexity":
            continue
        for Q in st.Q_mbit:
            row = {"technique": technique, "Q_mbit": Q}
            for initial in ("paper", "low_complexity"):
                options = dataclasses.replace(st.solver, initial=initial)
                t0 = time.perf_counter()
                res = [
                    r
                    for r in stage(technique, st.scenario, np.full(st.scenario.K, Q), options)
                    if isinstance(r, Result)
                ][0]
                row[initial] = {
                    "iterations": int(res.iterations),
                    "energy_j": res.energy_j,
                    "wall_s": time.perf_counter() - t0,
                    "feasible": bool(res.feasible),
                    "converged": bool(res.converged),
                }
            row["energy_change"] = row["low_complexity"]["energy_j"] / row["paper"]["energy_j"] - 1
            rows.append(row)
            if not as_json:
                p, w = row["paper"], row["low_complexity"]
                print(
                    f"{technique:<9} Q={Q:>5g}  paper: {p['iterations']:>3} it "
                    f"{p['wall_s']:>6.1f} s "
                    f"{p['energy_j']:>9.2f} J   low_complexity: {w['iterations']:>3} it "
                    f"{w['wall_s']:>6.1f} s {w['energy_j']:>9.2f} J   "
                    f"{100 * row['energy_change']:+.3f} %",
                    flush=True,
                )
    tot = {
        i: {
            "iterations": sum(r[i]["iterations"] for r in rows),
            "wall_s": sum(r[i]["wall_s"] for r in rows),
        }
        for i in ("paper", "low_complexity")
    }
    drop = 1.0 - tot["low_complexity"]["iterations"] / max(tot["paper"]["iterations"], 1)
    worst = max((r["energy_change"] for r in rows), default=0.0)
    all_ok = all(
        r[i]["feasible"] and r[i]["converged"] for r in rows for i in ("paper", "low_complexity")
    )
    default = (
        "low_complexity"
        if worst <= INITIAL_MAX_WORSE and drop >= INITIAL_MIN_ITER_DROP and all_ok
        else "paper"
    )
    summary = {
        "study": study,
        "total": tot,
        "iteration_drop": drop,
        "worst_energy_change": worst,
        "all_converged": all_ok,
        "rule_default": default,
    }
    if as_json:
        print(json.dumps({"cases": rows, **summary}, indent=2))
        return 0
    print(
        f"total: paper {tot['paper']['iterations']} iterations {tot['paper']['wall_s']:.0f} s; "
        f"low_complexity {tot['low_complexity']['iterations']} iterations "
        f"{tot['low_complexity']['wall_s']:.0f} s; iterations {-100 * drop:+.1f} %, "
        f"worst energy change {100 * worst:+.3f} %, all converged: {all_ok}"
    )
    print(
        f"rule (no energy worse by > {100 * INITIAL_MAX_WORSE:g} %, iterations down >= "
        f"{100 * INITIAL_MIN_ITER_DROP:g} %): default = {default}"
    )
    return 0


# ------------------------------------------------------------------ bench --sweep


def _run_case(case) -> dict:
    """One case of a study through its stage, in this process: what the stage did and the
    outcome of its result (:func:`pipeline.study.outcomes.judge`, as the runner judges it)."""
    from pipeline.solvers import stage
    from pipeline.study.outcomes import FAILED, NO_SOLVER_STATUSES, judge

    c0, t0 = time.process_time(), time.perf_counter()
    its, res = [], None
    where = case.axes_label() + (f" d{case.deployment}" if case.deployment is not None else "")
    row = {"technique": case.technique, "Q_mbit": float(case.Q_mbit), "axes": where}
    try:
        for rec in stage(case.technique, case.scenario, case.Q_vector, case.solver):
            if isinstance(rec, Iterate):
                its.append(rec)
            elif isinstance(rec, Result):
                res = rec
    except Exception as e:  # noqa: BLE001 - a failed case is a row, as in a sweep
        verdict_outcome, detail = FAILED, f"failed: {type(e).__name__}: {e}"
    else:
        if res is None:
            raise RuntimeError(f"{case.label()}: the stage ended without a Result")
        verdict = judge(
            res.feasible,
            res.converged,
            res.status,
            res.iterations,
            res.residuals,
            res.discretization_converged,
            int(res.T_s.shape[0]),
            res.refinements,
        )
        verdict_outcome, detail = verdict.outcome, verdict.detail()
    return {
        **row,
        "N": 0 if res is None else int(res.T_s.shape[0]),
        "sca_iterations": sum(it.solver_status not in NO_SOLVER_STATUSES for it in its),
        "coarse_iterations": sum(
            it.solver_status not in NO_SOLVER_STATUSES and it.coarsening > 1 for it in its
        ),
        "extrapolated": sum(it.solver_status == "extrapolated" for it in its),
        "ipm_iterations": int(sum(it.ipm_iterations for it in its)),
        "recoveries": sum(bool(it.recovery) for it in its),
        "cpu_s": time.process_time() - c0,
        "wall_s": time.perf_counter() - t0,
        "energy_j": float("nan") if res is None else float(res.energy_j),
        "outcome": verdict_outcome,
        "detail": detail,
    }


def bench_sweep(study: str = "fig7", overrides=(), as_json: bool = False) -> int:
    """Every case of ``study`` (``overrides``: ``--set`` values), one after the other in this
    process with no archive, Rerun or executor: per case the SCA iterations (exact solves,
    those of the coarse phase of solvers/coarse.py among them), extrapolated points,
    interior-point iterations, recoveries, CPU and wall time [s], E_tot [J] and the
    outcome; then the totals.  A change to the solver is measured on every case
    of the sweep, not on one.  Measured figures only, nothing asserted; the exit code follows
    the sweep's rule: 0 when every case converged, else 1."""
    from pipeline.study.cases import expand_study
    from pipeline.study.load import load_study

    st = load_study(study, list(overrides))
    cases = [c for c in expand_study(st) if c.kind == "sca"]
    rows = []
    head = (
        f"{'technique':<15} {'Q':>6} {'axes':<24} {'N':>5} {'SCA it':>6} {'coarse':>6} "
        f"{'extrap':>6} "
        f"{'IPM it':>7} {'recov':>5} {'CPU s':>7} {'wall s':>7} {'E_tot J':>11}  outcome"
    )
    if not as_json:
        import shlex

        print(
            " ".join(
                ["bench --sweep", shlex.quote(study)]
                + [f"--set {shlex.quote(o)}" for o in overrides]
            )
        )
        print(head)
    for case in cases:
        r = _run_case(case)
        rows.append(r)
        if not as_json:
            print(
                f"{r['technique']:<15} {r['Q_mbit']:>6g} {r['axes'][:24]:<24} {r['N']:>5} "
                f"{r['sca_iterations']:>6} {r['coarse_iterations']:>6} {r['extrapolated']:>6} "
                f"{r['ipm_iterations']:>7} "
                f"{r['recoveries']:>5} {r['cpu_s']:>7.2f} {r['wall_s']:>7.2f} "
                f"{r['energy_j']:>11.4f}  {r['detail']}",
                flush=True,
            )
    tot = {
        k: sum(r[k] for r in rows)
        for k in (
            "sca_iterations",
            "coarse_iterations",
            "extrapolated",
            "ipm_iterations",
            "recoveries",
            "cpu_s",
            "wall_s",
        )
    }
    converged = sum(r["outcome"] == "converged" for r in rows)
    summary = {
        "study": study,
        "overrides": list(overrides),
        "cases": len(rows),
        "converged": converged,
        "total": tot,
        "loadavg": _loadavg(),
    }
    if as_json:
        print(json.dumps({"rows": rows, **summary}, indent=2))
    else:
        print(
            f"total over {len(rows)} cases: {tot['sca_iterations']} SCA iterations "
            f"({tot['coarse_iterations']} coarse), "
            f"{tot['extrapolated']} extrapolated, {tot['ipm_iterations']} IPM iterations, "
            f"{tot['recoveries']} recoveries, case CPU {tot['cpu_s']:.1f} s, case wall "
            f"{tot['wall_s']:.1f} s; {converged} of {len(rows)} converged"
            + (f"; load average {summary['loadavg'][0]:.2f}" if summary["loadavg"] else "")
        )
    return 0 if converged == len(rows) else 1


# ------------------------------------------------------------------ bench --executor

#: the projection of ``bench --executor``: deployments x techniques x Q cases on workers
PROJECT_DEPLOYMENTS, PROJECT_WORKERS = 1000, 64
#: targets from 1 to 2 local workers on the 2-core machine, and of the client's own work
TARGET_SCALING, TARGET_CLIENT_FRACTION = 0.90, 0.02


def bench_executor(
    study: str = "deployments", overrides=(), jobs=(1, 2), as_json: bool = False
) -> int:
    """Run ``study`` (default the random deployments; ``overrides``: ``--set`` values, e.g.
    ``deployments.count=2``) from an empty cache once per entry of ``jobs`` (1: in this
    process, one case after another; N > 1: an embedded Dask LocalCluster of N workers), each
    as ``python -m pipeline run STUDY --rerun off`` in a fresh temporary artifact root.
    Prints cases per minute for each (cases / wall time of the run command, cluster start
    included), the scaling efficiency (rate with N workers / N / rate with 1), the client's
    overhead per case (verifying and writing a worker's archive, ``client_time_s`` of
    run.json, against the case's wall time), and the wall time projected for
    1,000 deployments x the study's techniques x its Q on 64 workers from the measured
    per-case wall times at 1 worker and the measured efficiency.  Measured figures only: exit
    0 unless a run failed (1; a run whose cases did not all converge, exit 1, is measured like
    any other).  Timings depend on what else the machine runs: the load
    average before and after each run is printed."""
    import json as _json
    import shutil
    import sys
    import tempfile
    from pathlib import Path

    from pipeline.study.load import load_study

    st = load_study(study, list(overrides))
    n_dep = st.deployments.count if st.kind == "deployments" else 1
    rows, rc = [], 0
    for n in jobs:
        tmp = Path(tempfile.mkdtemp(prefix="pipeline-bench-executor-"))
        cmd = [
            sys.executable,
            "-m",
            "pipeline",
            "run",
            study,
            "--out",
            str(tmp / "a"),
            "--rerun",
            "off",
            "--jobs",
            str(n),
        ] + [x for o in overrides for x in ("--set", o)]
        try:
            load0 = _loadavg()
            wall, code, tail = _timed(cmd)
            if code not in (0, 1):  # 1: some case did not converge, which is measured alike
                rc = 1
                print(f"run --jobs {n} exited {code}:\n{tail}", file=sys.stderr)
            log = _json.loads((tmp / "a" / st.name / "run.json").read_text(encoding="utf-8"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        cases = [c for c in log["cases"] if c.get("obtained") == "computed"]
        case_s = sum(c["wall_time_s"] for c in cases)
        client_s = sum(c.get("client_time_s", 0.0) for c in cases)
        rows.append(
            {
                "jobs": n,
                "cases": len(cases),
                "wall_s": wall,
                "cases_per_min": 60.0 * len(cases) / wall if wall else None,
                "case_wall_s_sum": case_s,
                "client_s_sum": client_s,
                "client_fraction": client_s / case_s if case_s else None,
                "loadavg_before": load0,
                "loadavg_after": _loadavg(),
            }
        )
    base = rows[0]
    for r in rows:
        r["scaling_efficiency"] = (
            r["cases_per_min"] / r["jobs"] / base["cases_per_min"]
            if base["cases_per_min"]
            else None
        )
    best = rows[-1]
    per_deployment_s = base["case_wall_s_sum"] / n_dep if n_dep else 0.0
    eff = best["scaling_efficiency"] or 1.0
    projected = PROJECT_DEPLOYMENTS * per_deployment_s / (PROJECT_WORKERS * min(eff, 1.0))
    summary = {
        "study": study,
        "overrides": list(overrides),
        "deployments": n_dep,
        "techniques": list(st.techniques),
        "Q_mbit": list(st.Q_mbit),
        "runs": rows,
        "case_s_per_deployment": per_deployment_s,
        "projected_wall_s": projected,
        "projection": f"{PROJECT_DEPLOYMENTS} deployments x {len(st.techniques)} "
        f"techniques x {len(st.Q_mbit)} Q on {PROJECT_WORKERS} workers",
    }
    if as_json:
        print(_json.dumps(summary, indent=2))
        return rc
    print(
        f"executor benchmark: run {study} {' '.join('--set ' + o for o in overrides)} "
        f"({n_dep} deployments, {len(st.techniques)} techniques x {len(st.Q_mbit)} Q)"
    )
    print(
        f"{'jobs':>4} {'cases':>5} {'wall [s]':>9} {'cases/min':>9} {'scaling':>8} "
        f"{'client/case':>11}  load avg before -> after"
    )
    for r in rows:
        cf = (
            "-"
            if r["client_fraction"] is None or r["jobs"] == 1
            else f"{100 * r['client_fraction']:.2f} %"
        )
        print(
            f"{r['jobs']:>4} {r['cases']:>5} {r['wall_s']:>9.1f} {r['cases_per_min']:>9.2f} "
            f"{100 * r['scaling_efficiency']:>7.0f}% {cf:>11}  "
            f"{r['loadavg_before']} -> {r['loadavg_after']}"
        )
    print(
        f"targets: scaling >= {100 * TARGET_SCALING:.0f} % from 1 to 2 workers, client "
        f"<= {100 * TARGET_CLIENT_FRACTION:.0f} % of case time (meaningless on a busy machine)"
    )
    print(
        f"projected: {summary['projection']}: {per_deployment_s:.0f} s of cases per "
        f"deployment (1 worker) -> {projected / 3600:.2f} h wall at {100 * min(eff, 1):.0f} % "
        f"efficiency"
    )
    return rc


def measure_compile() -> None:  # pragma: no cover - a measurement
    """Print the compile / per-iteration times behind
    :data:`pipeline.solvers.cvxpy_problems.USE_DPP` (default scenario,
    Q = 100 Mbit, from the paper's initial point): ``python -m pipeline bench --compile``."""
    from pipeline.model.channel import link_gains
    from pipeline.solvers.cvxpy_problems import CvxpyBackend
    from pipeline.solvers.initial import initial_point
    from pipeline.solvers.sca import tighten
    from pipeline.study.schema import Scenario, SolverOptions

    sc = Scenario()
    for technique in ("no_irs", "general", "matching"):
        g = link_gains(sc)
        if technique == "no_irs":
            g = g.without_irs()
        Q = np.full(sc.K, 100.0)
        st = tighten(sc, technique, g, initial_point(sc, technique, Q, SolverOptions(), g))
        N = st.lin.q_l.shape[0] - 1
        row = [f"{technique:<9} N = {N}"]
        for dpp in (False, True):
            b = CvxpyBackend(sc, technique, Q, dpp=dpp)
            first = b.step(st.lin)
            again = b.step(st.lin)
            row.append(
                f"{'DPP' if dpp else 'constants'}: first build {first.build_s:.2f} s "
                f"solve {first.solve_s:.2f} s, next build {again.build_s:.3f} s "
                f"solve {again.solve_s:.2f} s"
            )
        print("; ".join(row), flush=True)
