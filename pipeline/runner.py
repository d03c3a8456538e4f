"""Case expansion, content-addressed archive names, and one case's run (DESIGN.md 1).

A study expands into :class:`Case` records (plain, picklable data: techniques x Q sweep for
``kind = "sca"``, one case for ``kind = "rate"``, none for ``kind = "map"``).
:func:`run_case` runs one case's stage and feeds every record to the observers: the MCAP
:class:`~pipeline.archive.ArchiveWriter` (the record; its errors fail the case), the Rerun
live view (a view; its errors are warnings) and the progress bar.

Archive of a case: ``<out>/<study>/<technique>_Q<Q>_<case id>.mcap``.  The case id is the first
12 hex digits of the sha256 of the canonical JSON of everything that determines the result:
resolved scenario, technique, Q [Mbit] per UE, solver options, package version.  So the same
case in two studies has the same id and file name: a finished archive in this study's folder
is skipped, one in another study's folder under ``<out>`` is hard-linked here (a copy where
links are impossible), unless ``force``.  Every ``<out>/<study>/`` thus holds all archives of
its study.  A case id is claimed (``<out>/.claims/<id>.lock``, flock) before it is computed, so
two runs at once never compute or write one case twice.  An interrupted case leaves
``NAME.mcap.partial`` and is redone by the next run.  Sweeps of one or several studies
(:func:`run_study`, ``run all``) are in :mod:`pipeline.sweep`; they never stop at a failing
case and return 1 if any case failed (exception, or a Result that is not feasible), 130 on
Ctrl-C, 2 on bad input.  ``<out>/<study>/run.json`` records the outcome of every case of the
last run.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import archive as _archive
from . import provenance as _provenance
from .messages import _plain, dumps
from .config import ConfigError, Scenario, SolverOptions, Study
from .stage import Result

#: the module that implements each technique's stage (see pipeline/solvers/__init__.py)
_STAGE_MODULES = {"general": "pipeline.solvers.sca", "matching": "pipeline.solvers.sca",
                  "no_irs": "pipeline.solvers.sca", "low_complexity": "pipeline.solvers.lowcomplexity",
                  "rate_curve": "pipeline.ratecurve"}

#: folder under ``out`` of the per-case claim locks (hidden: not a study)
CLAIMS_DIR = ".claims"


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
         "package_version": _provenance.package_version()}
    if extra:
        d.update(extra)
    return d


def case_id(identity: dict) -> str:
    """12 hex digits of sha256 over canonical JSON (sorted keys, repr floats)."""
    return hashlib.sha256(dumps(_plain(identity)).encode()).hexdigest()[:12]


def _qtag(q: float) -> str:
    return f"{q:g}"


def expand_study(study: Study) -> list[Case]:
    """The cases of a study, in run order (technique-major, then Q as given).  A map study
    (Fig. 1) has none."""
    if study.kind == "map":
        return []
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


def check_study(study: Study) -> None:
    """Everything about ``study`` that can be checked before anything is written (raises
    :class:`ConfigError`): its techniques are built; a rate study's LoS probabilities."""
    check_techniques_built(study)
    if study.kind == "rate":
        from .ratecurve import check_rate_study

        check_rate_study(study)


# ---------------------------------------------------------------------------- one case

@dataclass
class Outcome:
    """What happened to one case.  ``status``: ok | skipped (archived in this study's folder)
    | linked (archived in another study's folder, hard-linked here) | failed | infeasible |
    busy (another process holds the claim and we did not wait)."""

    case_id: str
    technique: str
    Q_mbit: float
    archive: str
    status: str
    message: str = ""
    energy_j: float | None = None
    iterations: int | None = None
    wall_time_s: float = 0.0  # computing the case [s]; 0 when reused
    cpu_time_s: float = 0.0  # CPU time of the computing process for the case [s]

    @property
    def failed(self) -> bool:
        return self.status in ("failed", "infeasible")


def _stage_records(case: Case):
    if case.kind == "rate":
        from .ratecurve import rate_curve

        return rate_curve(case.study_obj)
    from . import solvers  # looked up at call time (tests substitute solvers.stage)

    return solvers.stage(case.technique, case.scenario, case.Q_vector, case.solver)


def _summarise_existing(case: Case, path: Path, status: str = "skipped",
                        message: str = "archived") -> Outcome:
    """Outcome of a case whose finished archive is ``path`` (reads its result only)."""
    base = dict(case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit,
                archive=str(path))
    try:
        _meta, res = _archive.read_result(path)
    except _archive.ArchiveError as e:
        return Outcome(**base, status="failed", message=str(e))
    if res is None:  # rate curve
        return Outcome(**base, status=status, message=message)
    return Outcome(**base, status=status if res.feasible else "infeasible",
                   message=f"{message} ({res.status})", energy_j=res.energy_j,
                   iterations=res.iterations)


# ------------------------------------------------------------- reuse across study folders

def is_current(path: Path) -> bool:
    """Whether a finished archive was computed by the running code (same code fingerprint);
    an unreadable archive is not current."""
    try:
        return _archive.read_provenance(path).get("code_fingerprint") == _provenance.code_fingerprint()
    except _archive.ArchiveError:
        return False


def find_archived(case: Case, out: Path) -> Path | None:
    """A finished archive of ``case`` (same case id, hence same file name) computed by the
    running code, in this study's folder, else in any other study folder under ``out``; None
    if there is none.  An archive of older code is stale: the case is computed again."""
    own = case.path(out)
    if own.is_file() and is_current(own):
        return own
    out = Path(out)
    if not out.is_dir():
        return None
    for d in sorted(out.iterdir()):
        if d.name.startswith(".") or d.name == case.study or not d.is_dir():
            continue
        p = d / case.filename
        if p.is_file() and is_current(p):
            return p
    return None


def link_archive(src: Path, dst: Path) -> str:
    """Make ``dst`` the same finished archive as ``src``: a hard link, or a copy where links
    are not possible (another file system); atomic (temp name, then rename), so ``dst`` is
    always absent or complete.  An ``.rrd`` view beside ``src`` comes along.  Returns
    ``"link"``, ``"copy"`` or ``"same"`` (``dst`` already is ``src``)."""
    src, dst = Path(src), Path(dst)
    how = "same"
    for s, d in ((src, dst), (src.with_suffix(".rrd"), dst.with_suffix(".rrd"))):
        if not s.is_file():
            continue
        if d.exists() and os.path.samefile(s, d):
            continue
        d.parent.mkdir(parents=True, exist_ok=True)
        tmp = d.with_name(f".{d.name}.{os.getpid()}.{threading.get_ident()}.link")
        try:
            os.link(s, tmp)
            h = "link"
        except OSError:
            shutil.copy2(s, tmp)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            h = "copy"
        os.replace(tmp, d)
        if s == src:
            how = h
    return how


def _reuse(case: Case, out: Path) -> Outcome | None:
    """The outcome of ``case`` if a finished archive exists (here: skipped; in another study
    folder: linked here), else None."""
    src = find_archived(case, out)
    if src is None:
        return None
    own = case.path(out)
    if src == own:
        return _summarise_existing(case, own)
    how = link_archive(src, own)
    return _summarise_existing(case, own, status="linked",
                               message=f"{'copied' if how == 'copy' else 'linked'} from {src.parent.name}")


class _Claim:
    """Exclusive claim of one case id under ``out`` (``<out>/.claims/<case id>.lock``, an
    ``flock``): whoever holds it computes the case; the kernel releases it when the holder
    dies, even by SIGKILL.  Lock files are never deleted (deleting one that another process
    waits on would let a third process claim a fresh file)."""

    def __init__(self, out: Path, case_id_: str, wait: bool):
        import fcntl

        d = Path(out) / CLAIMS_DIR
        d.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(d / f"{case_id_}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(self.fd)
            raise _archive.ArchiveBusy(f"case {case_id_}: another process is computing it") from None

    def release(self) -> None:
        os.close(self.fd)  # closing drops the flock


def run_case(case: Case, out: Path, force: bool = False, live=None, argv=None,
             log=print, progress=None, wait: bool = True) -> Outcome:
    """Run one case into its archive ``case.path(out)``, unless a finished archive of the
    same case id exists (and not ``force``): in this study's folder (``skipped``) or in
    another study's folder under ``out`` (hard-linked here, ``linked``).

    Concurrency: the case id is claimed first (:class:`_Claim`).  If another process holds
    the claim, ``wait=False`` returns status ``busy`` at once; ``wait=True`` blocks until the
    other process is done and then reuses its archive (or computes the case if it failed).
    ``live`` is a :class:`pipeline.live.LiveSession` or None; ``progress`` an extra observer
    (:class:`pipeline.progress.ProgressObserver`) or None.  KeyboardInterrupt propagates
    after the writer is closed (the ``.partial`` stays); any other exception fails the case.
    """
    path = case.path(out)
    if not force:
        o = _reuse(case, out)
        if o is not None:
            return o
    base = dict(case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit,
                archive=str(path))
    try:
        claim = _Claim(out, case.case_id, wait=False)
    except _archive.ArchiveBusy as e:
        if not wait:
            return Outcome(**base, status="busy", message=str(e))
        claim = _Claim(out, case.case_id, wait=True)
        o = _reuse(case, out)  # what the other process made (fresh, even under --force)
        if o is not None:
            claim.release()
            return o
    try:
        if not force:  # finished by another process between our look and our claim
            o = _reuse(case, out)
            if o is not None:
                return o
        return _compute(case, out, path, base, live, argv, log, progress)
    finally:
        claim.release()


def _compute(case, out, path, base, live, argv, log, progress) -> Outcome:
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        writer = _archive.ArchiveWriter(path, case.meta(), case.scenario.to_dict(),
                                        _provenance.provenance(argv), kind=case.kind)
    except _archive.ArchiveBusy as e:
        return Outcome(**base, status="busy", message=str(e))
    viewer = live.observer(case, path) if live is not None else None
    observers = [writer] + [o for o in (viewer, progress) if o is not None]
    if progress is not None:
        progress.on_start()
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
                       wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0)
    if viewer is not None:
        viewer.finish()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if result is None:
        return Outcome(**base, status="ok", wall_time_s=wall, cpu_time_s=cpu)
    return Outcome(**base, status="ok" if result.feasible else "infeasible",
                   message=result.status, energy_j=float(result.energy_j),
                   iterations=int(result.iterations), wall_time_s=wall, cpu_time_s=cpu)


# ---------------------------------------------------------------------------- a study

def run_study(study: Study, out: Path, force: bool = False, jobs: int | None = None,
              rerun: str = "save", rerun_url: str | None = None, progress_stream=None) -> int:
    """Run every case of ``study`` into ``<out>/<study>/``.  Returns the exit code:
    0 all cases fine, 1 some case failed, 2 bad input, 130 interrupted (Ctrl-C).

    ``rerun``: live-view sink, one of ``save`` (an .rrd beside each archive), ``spawn``,
    ``connect`` (to ``rerun_url``), ``serve`` (web viewer on 127.0.0.1), ``off``.
    ``jobs``: worker processes (None or 1: one case after another in this process).  With
    ``serve``, the server is started here and the workers connect to it.
    """
    from .sweep import run_studies

    return run_studies([study], out, force, jobs, rerun, rerun_url, progress_stream)


def list_studies(out: Path) -> int:
    """Print every study (from ``studies/*.toml`` and from ``out``), its case count, how
    many of its cases are archived (complete, in its folder) or partial, and how many more
    are archived in another study's folder (``elsewhere``: reused by the next run, not
    recomputed).  Returns 0, or 2 if a study file is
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
        other = sum(not c.path(out).is_file() and find_archived(c, out) is not None for c in cases)
        rows.append((study.name, study.kind, len(cases), done, part, other, study.title))
    if out.is_dir():
        for d in sorted(p for p in out.iterdir() if p.is_dir() and p.name not in seen):
            done = len(list(d.glob("*.mcap")))
            part = len(list(d.glob("*.mcap" + _archive.PARTIAL_SUFFIX)))
            if (done or part) and not d.name.startswith("."):
                rows.append((d.name, "?", None, done, part, "-", "(no study file)"))
    print(f"{'study':<16} {'kind':<5} {'cases':>5} {'archived':>8} {'partial':>7} {'elsewhere':>9}  title")
    for name, kind, n, done, part, other, title in rows:
        print(f"{name:<16} {kind:<5} {'-' if n is None else n:>5} {done:>8} {part:>7} {other:>9}  {title}")
    return rc
