"""Case expansion, content-addressed archive names, and the loop that runs cases (DESIGN.md 1).

A study expands into :class:`Case` records (plain, picklable data: techniques x Q sweep for
``kind = "sca"``, one case for ``kind = "rate"``).  :func:`run_case` runs one case's stage and
feeds every record to the observers: the MCAP :class:`~pipeline.archive.ArchiveWriter` (the
record; its errors fail the case) and the Rerun live view (a view; its errors are warnings).

Archive of a case: ``<out>/<study>/<technique>_Q<Q>_<case id>.mcap``.  The case id is the first
12 hex digits of the sha256 of the canonical JSON of everything that determines the result:
resolved scenario, technique, Q [Mbit] per UE, solver options, package version.  A finished
archive is skipped unless ``force``; an interrupted case leaves ``NAME.mcap.partial`` and is
redone by the next run.  A failing case never stops the sweep; :func:`run_study` returns 1 if
any case failed (exception, or a Result that is not feasible), 130 on Ctrl-C, 2 on bad input.
``<out>/<study>/run.json`` records the outcome of every case of the last run.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import archive as _archive
from .config import ConfigError, Scenario, SolverOptions, Study
from .stage import Result

#: the module that implements each technique's stage (see pipeline/solvers/__init__.py)
_STAGE_MODULES = {"general": "pipeline.solvers.sca", "matching": "pipeline.solvers.sca",
                  "no_irs": "pipeline.solvers.sca", "low_complexity": "pipeline.solvers.lowcomplexity",
                  "rate_curve": "pipeline.ratecurve"}


@dataclass(frozen=True)
class Case:
    """One technique at one data constraint.  ``Q_mbit`` is per UE [Mbit], the same for all K."""

    study: str
    technique: str
    Q_mbit: float
    scenario: Scenario
    solver: SolverOptions
    case_id: str
    filename: str
    kind: str = "sca"
    study_obj: Study | None = field(default=None, compare=False, repr=False)  # rate cases only

    @property
    def Q_vector(self) -> np.ndarray:
        """[K] data constraint per UE [Mbit]."""
        return np.full(len(self.scenario.q_U), float(self.Q_mbit))

    def meta(self) -> dict:
        """The ``case`` metadata record of the archive."""
        return {"study": self.study, "case_id": self.case_id, "technique": self.technique,
                "Q_mbit": self.Q_vector.tolist() if self.kind == "sca" else None,
                "solver": self.solver.to_dict()}

    def path(self, out: Path) -> Path:
        return Path(out) / self.study / self.filename


def case_identity(technique: str, scenario: Scenario, Q_mbit, solver: SolverOptions,
                  extra: dict | None = None) -> dict:
    """Everything that determines a case's result (hashed into its id)."""
    d = {"technique": technique, "scenario": scenario.to_dict(),
         "Q_mbit": [float(q) for q in np.atleast_1d(Q_mbit)], "solver": solver.to_dict(),
         "package_version": _archive.package_version()}
    if extra:
        d.update(extra)
    return d


def case_id(identity: dict) -> str:
    """12 hex digits of sha256 over canonical JSON (sorted keys, repr floats)."""
    return hashlib.sha256(_archive.dumps(_archive._plain(identity)).encode()).hexdigest()[:12]


def _qtag(q: float) -> str:
    return f"{q:g}"


def expand_study(study: Study) -> list[Case]:
    """The cases of a study, in run order (technique-major, then Q ascending as given)."""
    if study.kind == "rate":
        ident = case_identity("rate_curve", study.scenario, [], study.solver,
                              {"rate": study.rate.to_dict()})
        cid = case_id(ident)
        return [Case(study.name, "rate_curve", 0.0, study.scenario, study.solver, cid,
                     f"rate_curve_{cid}.mcap", kind="rate", study_obj=study)]
    K = len(study.scenario.q_U)
    cases = []
    for t in study.techniques:
        for q in study.Q_mbit:
            cid = case_id(case_identity(t, study.scenario, np.full(K, float(q)), study.solver))
            cases.append(Case(study.name, t, float(q), study.scenario, study.solver, cid,
                              f"{t}_Q{_qtag(float(q))}_{cid}.mcap"))
    return cases


def check_techniques_built(study: Study) -> None:
    """A technique whose stage is not implemented yet is an error before anything runs."""
    techniques = ("rate_curve",) if study.kind == "rate" else study.techniques
    for t in techniques:
        mod = _STAGE_MODULES.get(t)
        if mod is None or importlib.util.find_spec(mod) is None:
            where = f" ({mod.replace('.', '/')}.py is missing)" if mod else ""
            raise ConfigError(f"{study.source or study.name}: technique {t!r} is not built yet{where}")


# ---------------------------------------------------------------------------- one case

@dataclass
class Outcome:
    """What happened to one case.  ``status``: ok | skipped | failed | infeasible | busy."""

    case_id: str
    technique: str
    Q_mbit: float
    archive: str
    status: str
    message: str = ""
    energy_j: float | None = None
    iterations: int | None = None
    wall_time_s: float = 0.0

    @property
    def failed(self) -> bool:
        return self.status in ("failed", "infeasible")


def _stage_records(case: Case):
    if case.kind == "rate":
        from .ratecurve import rate_curve

        return rate_curve(case.study_obj)
    from . import solvers  # looked up at call time (tests substitute solvers.stage)

    return solvers.stage(case.technique, case.scenario, case.Q_vector, case.solver)


def _summarise_existing(case: Case, path: Path) -> Outcome:
    base = dict(case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit,
                archive=str(path))
    try:
        arch = _archive.read_archive(path)
    except _archive.ArchiveError as e:
        return Outcome(**base, status="failed", message=str(e))
    res = arch.result
    if res is None:  # rate curve
        return Outcome(**base, status="skipped", message="archived")
    return Outcome(**base, status="skipped" if res.feasible else "infeasible",
                   message=f"archived ({res.status})", energy_j=res.energy_j,
                   iterations=res.iterations)


def run_case(case: Case, out: Path, force: bool = False, live=None, argv=None,
             log=print) -> Outcome:
    """Run one case into its archive unless a finished archive exists (and not ``force``).

    ``live`` is a :class:`pipeline.live.LiveSession` or None.  KeyboardInterrupt propagates
    after the writer is closed (the ``.partial`` stays); any other exception fails the case.
    """
    path = case.path(out)
    if path.exists() and not force:
        return _summarise_existing(case, path)
    base = dict(case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit,
                archive=str(path))
    t0 = time.perf_counter()
    try:
        writer = _archive.ArchiveWriter(path, case.meta(), case.scenario.to_dict(),
                                        _archive.provenance(argv), kind=case.kind)
    except _archive.ArchiveBusy as e:
        return Outcome(**base, status="busy", message=str(e))
    viewer = live.observer(case, path) if live is not None else None
    observers = [writer] + ([viewer] if viewer is not None else [])
    result = None
    iterations = 0
    try:
        if case.kind == "rate":
            curve = _stage_records(case)
            writer.on_rate_curve(curve)
        else:
            for rec in _stage_records(case):
                if isinstance(rec, Result):
                    result = rec
                    for o in observers:
                        o.on_result(rec)
                else:
                    iterations = rec.iteration
                    for o in observers:
                        o.on_iterate(rec)
            if result is None:
                raise RuntimeError("the stage ended without a Result")
        writer.finish()
    except KeyboardInterrupt:
        writer.abort()
        if viewer is not None:
            viewer.abort()
        raise
    except Exception as e:  # a numerical failure of one case never kills the sweep
        writer.abort()
        if viewer is not None:
            viewer.abort()
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        log(f"    case {case.case_id} failed at iteration {iterations}: {tb}", file=sys.stderr)
        return Outcome(**base, status="failed", message=tb, iterations=iterations,
                       wall_time_s=time.perf_counter() - t0)
    if viewer is not None:
        viewer.finish()
    wall = time.perf_counter() - t0
    if result is None:
        return Outcome(**base, status="ok", wall_time_s=wall)
    return Outcome(**base, status="ok" if result.feasible else "infeasible",
                   message=result.status, energy_j=float(result.energy_j),
                   iterations=int(result.iterations), wall_time_s=wall)


# ---------------------------------------------------------------------------- a study

def _write_run_log(folder: Path, study: Study, outcomes: list[Outcome], interrupted: bool) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    doc = {"study": study.name, "source": study.source, "interrupted": interrupted,
           "cases": [o.__dict__ for o in outcomes]}
    tmp = folder / "run.json.partial"
    tmp.write_text(json.dumps(_archive._plain(doc), indent=1), encoding="utf-8")
    os.replace(tmp, folder / "run.json")


def _fmt(o: Outcome) -> str:
    e = f"E = {o.energy_j:.6g} J" if o.energy_j is not None else ""
    it = f"{o.iterations} it" if o.iterations is not None else ""
    extra = ", ".join(x for x in (e, it, f"{o.wall_time_s:.2f} s" if o.status != "skipped" else "",
                                  o.message) if x)
    return f"{o.status:<10} {extra}"


def run_study(study: Study, out: Path, force: bool = False, jobs: int | None = None,
              rerun: str = "save", rerun_url: str | None = None) -> int:
    """Run every case of ``study`` into ``<out>/<study>/``.  Returns the exit code:
    0 all cases fine, 1 some case failed, 2 bad input, 130 interrupted (Ctrl-C).

    ``rerun``: live-view sink, one of ``save`` (an .rrd beside each archive), ``spawn``,
    ``connect`` (to ``rerun_url``), ``serve`` (web viewer on 127.0.0.1), ``off``.
    ``jobs``: worker processes (None or 1: one case after another in this process).  With
    ``serve``, the server is started here and the workers connect to it.
    """
    out = Path(out)
    try:
        check_techniques_built(study)
        cases = expand_study(study)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    live = None
    if rerun != "off":
        from .live import LiveSession

        try:
            live = LiveSession(rerun, rerun_url)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    folder = out / study.name
    outcomes: list[Outcome] = []
    interrupted = False
    jobs = 1 if jobs is None else max(int(jobs), 1)
    print(f"study {study.name}: {len(cases)} cases -> {folder}" + (f" ({jobs} jobs)" if jobs > 1 else ""))
    try:
        if jobs > 1 and len(cases) > 1:
            outcomes = _run_parallel(cases, out, force, jobs, live)
        else:
            for i, case in enumerate(cases, 1):
                label = f"[{i}/{len(cases)}] {case.technique} Q={_qtag(case.Q_mbit)} {case.case_id}"
                print(f"{label} ...", flush=True)
                o = run_case(case, out, force=force, live=live)
                outcomes.append(o)
                print(f"{label} {_fmt(o)}", flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print(f"interrupted: finished cases are archived; the current one is left as .partial "
              f"and is redone by the next run", file=sys.stderr)
    finally:
        if live is not None:
            live.close()
        _write_run_log(folder, study, outcomes, interrupted)
    failed = [o for o in outcomes if o.failed or o.status == "busy"]
    for o in failed:
        print(f"FAILED {o.technique} Q={_qtag(o.Q_mbit)} {o.case_id}: {o.status}: {o.message}",
              file=sys.stderr)
    if interrupted:
        return 130
    return 1 if failed else 0


def _worker(case: Case, out: Path, force: bool, mode: str, url: str | None) -> Outcome:
    live = None
    if mode != "off":
        from .live import LiveSession

        live = LiveSession(mode, url)
    return run_case(case, out, force=force, live=live)


def _run_parallel(cases: list[Case], out: Path, force: bool, jobs: int, live) -> list[Outcome]:
    """Cases in ``jobs`` worker processes; outcomes in case order.  Each case's archive is
    claimed by its writer's lock, so concurrent runs never write one file twice."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    mode, url = ("off", None) if live is None else (live.mode, live.url)
    if mode == "serve":
        live._start_server()
        mode, url = "connect", f"rerun+http://127.0.0.1:{live.grpc_port}/proxy"
    results: dict[int, Outcome] = {}
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = {pool.submit(_worker, c, out, force, mode, url): i for i, c in enumerate(cases)}
        try:
            for n, fut in enumerate(as_completed(futs), 1):
                i = futs[fut]
                c = cases[i]
                try:
                    o = fut.result()
                except Exception as e:  # a worker that died (e.g. killed) fails its case only
                    o = Outcome(c.case_id, c.technique, c.Q_mbit, str(c.path(out)), "failed",
                                f"worker process failed: {type(e).__name__}: {e}")
                results[i] = o
                print(f"[{n}/{len(cases)}] {c.technique} Q={_qtag(c.Q_mbit)} {c.case_id} {_fmt(o)}",
                      flush=True)
        except KeyboardInterrupt:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return [results[i] for i in sorted(results)]


def list_studies(out: Path) -> int:
    """Print every study (from ``studies/*.toml`` and from ``out``), its case count and how
    many of its cases are archived (complete) or partial.  Returns 0, or 2 if a study file is
    invalid (reported, the listing goes on)."""
    from .config import STUDIES_DIR, load_study

    out = Path(out)
    rc = 0
    rows = []
    seen = set()
    for toml in sorted(STUDIES_DIR.glob("*.toml")):
        try:
            study = load_study(str(toml))
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            rc = 2
            continue
        seen.add(study.name)
        cases = expand_study(study)
        done = sum(c.path(out).is_file() for c in cases)
        part = sum(_archive.partial_path(c.path(out)).is_file() for c in cases)
        rows.append((study.name, study.kind, len(cases), done, part, study.title))
    if out.is_dir():
        for d in sorted(p for p in out.iterdir() if p.is_dir() and p.name not in seen):
            done = len(list(d.glob("*.mcap")))
            part = len(list(d.glob("*.mcap" + _archive.PARTIAL_SUFFIX)))
            if done or part:
                rows.append((d.name, "?", None, done, part, "(no study file)"))
    print(f"{'study':<16} {'kind':<5} {'cases':>5} {'archived':>8} {'partial':>7}  title")
    for name, kind, n, done, part, title in rows:
        print(f"{name:<16} {kind:<5} {'-' if n is None else n:>5} {done:>8} {part:>7}  {title}")
    return rc
