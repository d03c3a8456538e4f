"""One case's run (docs/design.md section 1): cache check, claim, compute, outcome.

:func:`run_case` runs one :class:`pipeline.study.cases.Case` into its archive
``<out>/<study>/<technique>_Q<Q>_<case id>.mcap`` and feeds every record to the observers: the
MCAP :class:`~pipeline.store.archive.ArchiveWriter` (the record; its errors fail the case), the
Rerun live view and the progress bar (views; their errors are warnings).  A finished,
verified archive of the same case id made by the running code is reused: in this study's
folder it is ``archived``, in another study's folder under ``<out>`` it is hard-linked here
(a copy where links are impossible), ``linked``, unless ``force``.  A case id is claimed
(``<out>/.claims/<id>.lock``, flock) before it is computed, so two runs at once never
compute or write one case twice.  An interrupted case leaves ``NAME.mcap.partial`` and is
redone by the next run.  Sweeps of one or several studies (``run_study``, ``run all``) are
in :mod:`pipeline.run.sweep`; ``list_studies`` (the ``list`` verb) is here.
"""
from __future__ import annotations

import os
import signal
import stat
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path


from pipeline.store import archive as _archive
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case, expand_study
from pipeline.store import provenance as _provenance
from pipeline.store import safeio
from pipeline.study.schema import ConfigError, Study
from pipeline.model.power import reference_speeds
from pipeline.study.stage import Result

#: folder under ``out`` of the per-case claim locks (hidden: not a study)
CLAIMS_DIR = ".claims"


@contextmanager
def sigint_deferred(act: bool = True):
    """A Ctrl-C in the block is noted and handed to the SIGINT handler after it (Python's
    default raises KeyboardInterrupt; in the main thread only, and not where SIGINT is
    ignored): the client finishes archiving a case, or writing run.json, before it stops.
    ``act`` False: a noted Ctrl-C is dropped (the run is stopping already)."""
    seen: list[int] = []
    try:
        old = signal.getsignal(signal.SIGINT)
        if not callable(old):  # ignored (a background job) or not Python's: left as it is
            yield
            return
        signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if seen and act:
        old(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt



def check_study(study: Study) -> None:
    """What the executor checks before anything is written beyond the study's own validation
    (raises :class:`ConfigError`): a rate study's LoS probabilities."""
    if study.kind == "rate":
        from pipeline.solvers.ratecurve import check_rate_study

        check_rate_study(study)


def check_case(case: Case, src: str, memo: dict | None = None) -> None:
    """What the run checks of each case before anything is written (raises
    :class:`ConfigError` naming ``src``, the study's file): with ``solver.no_fly``, that the
    start of Algorithm 1 can go around the zones (solvers/initial.check_start; zones that
    overlap can enclose q_0, q_F or a UE).  ``memo``: the answers so far, by scenario,
    options (and Q, which only Algorithm 2's start depends on), so that the cases of a Q
    sweep are checked once.  Any other error of the start is the case's own, at its run."""
    if case.kind != "sca" or not case.solver.no_fly:
        return
    from pipeline.solvers.detour import NoRoute
    from pipeline.solvers.initial import check_start

    key = (repr(case.scenario), repr(case.solver),
           case.Q_mbit if case.solver.initial != "paper" else None)
    if memo is not None and key in memo:
        why = memo[key]
    else:
        why = None
        try:
            check_start(case.scenario, case.Q_vector, case.solver)
        except NoRoute as e:
            why = str(e)
        except Exception:  # e.g. Algorithm 2's plan: the case fails with it when it runs
            pass
        if memo is not None:
            memo[key] = why
    if why is not None:
        where = f" ({case.axes_label()})" if case.axes else ""
        dep = f" (deployment {case.deployment})" if case.deployment is not None else ""
        raise ConfigError(f"{src}: solver.no_fly: {why}{where}{dep}")


# ---------------------------------------------------------------------------- one case

@dataclass
class Outcome:
    """What happened to one case (one entry of ``run.json``).

    ``outcome``: converged | not_converged | solver_stopped | infeasible | failed
    (:mod:`pipeline.study.outcomes`), None while ``busy``; ``obtained``: computed | archived (its
    finished archive was in this study's folder) | linked (from another study's folder) |
    busy (another process holds the claim and we did not wait).  A reused archive reports
    the outcome of the result stored in it.  ``message``: the outcome in words
    (:meth:`pipeline.study.outcomes.Verdict.detail`); ``origin``: where a linked archive came from
    (``linked from fig3``, ``copied from fig3``); ``solver_status``: the stage's last status
    (Clarabel's, ``closed_form``) or the exception; ``violations``: constraint of the
    original problem -> amount missed, for an infeasible result."""

    case_id: str
    technique: str
    Q_mbit: float
    archive: str
    outcome: str | None
    obtained: str = _outcomes.COMPUTED
    message: str = ""
    origin: str = ""
    energy_j: float | None = None
    iterations: int | None = None
    solver_status: str = ""
    violations: dict = field(default_factory=dict)
    wall_time_s: float = 0.0  # computing the case [s]; 0 when reused
    cpu_time_s: float = 0.0  # CPU time of the computing process for the case [s]
    attempts: int = 0  # times a worker started computing it (> 1: a worker was lost); 0 reused
    worker: str = ""  # the Dask worker that computed it ("" in this process)
    client_time_s: float = 0.0  # verifying and writing a worker's archive here [s]

    @property
    def ok(self) -> bool:
        """Converged to a feasible result: the only outcome that keeps the exit code 0."""
        return self.outcome == _outcomes.CONVERGED

    @property
    def outcome_text(self) -> str:
        return _outcomes.TEXT.get(self.outcome, self.obtained)


def judged(base: dict, verdict: _outcomes.Verdict, obtained: str = _outcomes.COMPUTED,
           origin: str = "", **numbers) -> Outcome:
    """The Outcome of a case (``base``: case_id, technique, Q_mbit, archive) judged
    ``verdict``; ``numbers``: energy_j, iterations, wall_time_s, cpu_time_s."""
    return Outcome(**base, outcome=verdict.outcome, obtained=obtained, message=verdict.detail(),
                   origin=origin, solver_status=verdict.solver_status,
                   violations=dict(verdict.violations), **numbers)


def busy(base: dict, message: str) -> Outcome:
    """Another process computes the case and we did not wait: no outcome yet."""
    return Outcome(**base, outcome=None, obtained=_outcomes.BUSY, message=message)


def case_base(case: Case, path: Path) -> dict:
    """The ``base`` of :func:`judged` for ``case`` with its archive at ``path``."""
    return dict(case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit,
                archive=str(path))


def crashed(c: Case, out: Path, e: Exception) -> Outcome:
    """The ``failed`` outcome of a case whose run raised ``e`` outside the stage (its archive
    could not be written): the sweep goes on with the next case."""
    return judged(case_base(c, c.path(out)), _outcomes.failure(f"{type(e).__name__}: {e}"))


def _stage_records(case: Case):
    if case.kind == "rate":
        from pipeline.solvers.ratecurve import rate_curve

        return rate_curve(case.study_obj)
    from pipeline import solvers  # looked up at call time (tests substitute solvers.stage)

    return solvers.stage(case.technique, case.scenario, case.Q_vector, case.solver)


def _summarise_existing(case: Case, path: Path, res, obtained: str = _outcomes.ARCHIVED,
                        origin: str = "") -> Outcome:
    """Outcome of a case whose finished archive ``path`` was verified and read (``res``: its
    Result, None for a rate curve): the outcome of the stored result, obtained archived or
    linked (``origin``: from where)."""
    base = case_base(case, path)
    if res is None:  # rate curve
        return judged(base, _outcomes.finished(), obtained, origin)
    return judged(base, _outcomes.judge_result(res), obtained, origin,
                  energy_j=float(res.energy_j), iterations=int(res.iterations))


# ------------------------------------------------------------- reuse across study folders

REJECTED_SUFFIX = ".rejected"


def _file_state(path: Path):
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _checked(path: Path, reject: bool = False, log=print):
    """``(metadata, result)`` of a finished archive that is verified (every byte, its content
    digest, its case id against its file name and its own metadata:
    :func:`pipeline.store.archive.read_verified`) and was computed by the running code (same code
    fingerprint); None otherwise (an archive of older code is stale: the case is computed
    again).  With ``reject``, an archive that fails verification is never left to be served:
    it is moved aside to ``NAME.rejected`` with one line on stderr, provided it is still the
    file that failed (a run that has just renamed a fresh archive into place keeps it)."""
    before = _file_state(path)
    try:
        meta, res = _archive.read_verified(path)
    except _archive.ArchiveError as e:
        if reject:
            aside = Path(str(path) + REJECTED_SUFFIX)
            if _file_state(path) != before:
                moved = "not moved aside: it was replaced while being checked"
            else:
                try:
                    os.replace(path, aside)
                    moved = f"moved aside to {aside.name}"
                except OSError as oe:
                    moved = f"could not move it aside ({oe.strerror})"
            log(f"rejected {e}; {moved}; the case is computed again", file=sys.stderr)
        return None
    if meta["provenance"].get("code_fingerprint") != _provenance.code_fingerprint():
        return None
    return meta, res


def is_current(path: Path) -> bool:
    """Whether ``path`` is a verified archive of the running code (:func:`_checked`); reads
    only."""
    return _checked(path) is not None


def _find(case: Case, out: Path, log=print, reject: bool = True):
    """``(path, result)`` of a finished, verified archive of ``case`` (same case id, hence
    same file name) computed by the running code, in this study's folder, else in any other
    study folder under ``out``; None if there is none.  With ``reject``, archives that fail
    verification on the way are moved aside (:func:`_checked`)."""
    own = case.path(out)
    if _safe_source(own, out):
        got = _checked(own, reject, log)
        if got is not None:
            return own, got[1]
    out = Path(out)
    if not out.is_dir():
        return None
    for d in sorted(out.iterdir()):
        if d.name.startswith(".") or d.name == case.study or not d.is_dir():
            continue
        p = d / case.filename
        if _safe_source(p, out):
            got = _checked(p, reject, log)
            if got is not None:
                return p, got[1]
    return None


def find_archived(case: Case, out: Path, log=print, reject: bool = True) -> Path | None:
    """The path of :func:`_find`: a verified archive of ``case`` of the running code, here or
    in another study folder under ``out``; ``reject=False`` for a read-only look (``list``)."""
    found = _find(case, out, log, reject)
    return None if found is None else found[0]


def _safe_source(p: Path, out: Path) -> bool:
    """Whether ``p`` may serve as a finished archive: a regular file, not a symlink, that
    resolves inside the artifact root ``out`` (a study folder linked to elsewhere does not)."""
    try:
        st = os.lstat(p)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and safeio.is_inside(p, out)


def link_archive(src: Path, dst: Path, root: Path | None = None) -> str:
    """Make ``dst`` the same finished archive as ``src`` (:func:`pipeline.store.safeio.link_or_copy`:
    a hard link, or a copy where links are not possible; atomic, a symlink at ``dst`` is
    replaced, not followed).  An ``.rrd`` view beside ``src`` comes along (unless it is a link).
    ``root``: the artifact root; ``src`` must be a regular file (not a symlink) inside it and
    ``dst`` must resolve inside it, else :class:`pipeline.store.safeio.UnsafePath`.  Returns
    ``"link"``, ``"copy"`` or ``"same"`` (``dst`` already is ``src``)."""
    src, dst = Path(src), Path(dst)
    how = "same"
    for s, d in ((src, dst), (src.with_suffix(".rrd"), dst.with_suffix(".rrd"))):
        if not os.path.lexists(s):
            continue
        if not _safe_source(s, root if root is not None else s.parent):
            if s == src:
                raise safeio.UnsafePath(f"{s}: not a regular file inside {root}; not used as "
                                        f"a cached archive")
            continue  # a linked .rrd view is left out
        if _same_file(s, d):
            continue
        h = safeio.link_or_copy(s, d, root)
        if s == src:
            how = h
    return how


def _same_file(a: Path, b: Path) -> bool:
    """Whether names ``a`` and ``b`` are one file (links not followed)."""
    try:
        sa, sb = os.lstat(a), os.lstat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _reuse(case: Case, out: Path) -> Outcome | None:
    """The outcome of ``case`` if a finished archive exists (here: obtained ``archived``; in
    another study folder: linked here, ``linked``), else None."""
    found = _find(case, out)
    if found is None:
        return None
    src, res = found
    own = case.path(out)
    if src == own:
        return _summarise_existing(case, own, res)
    how = link_archive(src, own, out)
    return _summarise_existing(case, own, res, obtained=_outcomes.LINKED,
                               origin=f"{'copied' if how == 'copy' else 'linked'} from {src.parent.name}")


class _Claim:
    """Exclusive claim of one case id under ``out`` (``<out>/.claims/<case id>.lock``, an
    ``flock``): whoever holds it computes the case; the kernel releases it when the holder
    dies, even by SIGKILL.  Lock files are never deleted (deleting one that another process
    waits on would let a third process claim a fresh file)."""

    def __init__(self, out: Path, case_id_: str, wait: bool):
        d = safeio.ensure_dir(Path(out) / CLAIMS_DIR, out)
        try:
            self.fd = safeio.open_locked(d / f"{case_id_}.lock", wait=wait)
        except BlockingIOError:
            raise _archive.ArchiveBusy(f"case {case_id_}: another process is computing it") from None

    def release(self) -> None:
        os.close(self.fd)  # closing drops the flock


def run_case(case: Case, out: Path, force: bool = False, live=None, argv=None,
             log=print, progress=None) -> Outcome:
    """Run one case into its archive ``case.path(out)``, unless a finished archive of the
    same case id exists (and not ``force``): in this study's folder (obtained ``archived``)
    or in another study's folder under ``out`` (hard-linked here, ``linked``); either way
    the Outcome is that of the archived result.

    Concurrency: the case id is claimed first (:class:`_Claim`).  If another process holds
    the claim, this blocks until the other process is done and then reuses its archive (or
    computes the case if it failed).
    ``live`` is a :class:`pipeline.run.live.LiveSession` or None; ``progress`` an extra observer
    (:class:`pipeline.run.progress.ProgressObserver`) or None.  KeyboardInterrupt propagates
    after the writer is closed (the ``.partial`` stays); any other exception fails the case.
    """
    path = case.path(out)
    if not force:
        o = _reuse(case, out)
        if o is not None:
            return o
    base = case_base(case, path)
    try:
        claim = _Claim(out, case.case_id, wait=False)
    except _archive.ArchiveBusy:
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


def _notify(views, method: str, *args) -> None:
    """Call ``method`` of every view (an Observer other than the archive writer); an error of
    a view is one warning and never fails the case (docs/design.md section 4)."""
    import warnings

    for v in views:
        try:
            getattr(v, method)(*args)
        except Exception as e:  # a view's failure of any kind
            warnings.warn(f"{type(v).__name__}.{method} failed: {type(e).__name__}: {e}",
                          RuntimeWarning, stacklevel=2)


class _SigintSeen:
    """A SIGINT handler for the case's computation in the main thread: it records the signal
    and raises KeyboardInterrupt as Python's default does.  Clarabel turns a KeyboardInterrupt
    raised inside it into ``Exception('Invalid A update data')``; with this record, an
    exception that follows a Ctrl-C is the interrupt, not a failed case.
    Elsewhere (a worker thread) it installs nothing and has seen nothing."""

    def __enter__(self):
        import signal
        import threading

        self.seen, self._prev = False, None
        if threading.current_thread() is not threading.main_thread():
            return self
        prev = signal.getsignal(signal.SIGINT)
        if prev in (signal.SIG_IGN, None):  # SIGINT ignored (a background job): keep it so
            return self
        chained = prev if callable(prev) else signal.default_int_handler

        def on_sigint(signum, frame):
            self.seen = True
            chained(signum, frame)  # the handler that was there: Python's raises

        try:
            self._prev = signal.signal(signal.SIGINT, on_sigint)
        except (ValueError, OSError):  # not the main interpreter's thread after all
            self._prev = None
        return self

    def __exit__(self, *exc):
        import signal

        if self._prev is not None:
            signal.signal(signal.SIGINT, self._prev)
        return False


def _compute(case, out, path, base, live, argv, log, progress) -> Outcome:
    with _SigintSeen() as sigint:
        return _compute_watched(case, out, path, base, live, argv, log, progress, sigint)


def _compute_watched(case, out, path, base, live, argv, log, progress, sigint) -> Outcome:
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        # the subproblem formulation that computed it (also in the case's solver options)
        prov = dict(_provenance.provenance(argv), model=reference_speeds(case.scenario),
                    solver_backend=case.solver.backend)
        writer = _archive.ArchiveWriter(path, case.meta(), case.scenario.to_dict(), prov,
                                        kind=case.kind, root=out)
    except _archive.ArchiveBusy as e:
        return busy(base, str(e))
    viewer = live.observer(case, path) if live is not None else None
    if getattr(viewer, "rrd", None) is None:  # no .rrd this time: drop an interrupted one's
        try:                                   # .partial (we hold the case's claim)
            safeio.clear_name(Path(str(path.with_suffix(".rrd")) + _archive.PARTIAL_SUFFIX))
        except OSError:
            pass  # a directory there: left alone, it is not ours to remove
    # every sink is a pipeline.study.stage.Observer, called alike: the writer first (it is the
    # record: its errors fail the case), then the views, whose errors are one warning each
    views = [o for o in (viewer, progress) if o is not None]
    _notify(views, "on_start")
    result = None
    iterations = 0
    try:
        if case.kind == "rate":  # one curve, no iterations: the archive is its only sink
            curve = _stage_records(case)
            writer.on_rate_curve(curve)
        else:
            for rec in _stage_records(case):
                if isinstance(rec, Result):
                    result = rec
                    writer.on_result(rec)
                    _notify(views, "on_result", rec)
                else:
                    iterations = rec.iteration
                    writer.on_iterate(rec)
                    _notify(views, "on_iterate", rec)
            if result is None:
                raise RuntimeError("the stage ended without a Result")
        writer.close(True)
    except KeyboardInterrupt:
        writer.close(False)
        _notify(views, "close", False)
        raise
    except Exception as e:  # a numerical failure of one case never kills the sweep
        writer.close(False)
        _notify(views, "close", False)
        if sigint.seen:  # a Ctrl-C that a C extension turned into this exception
            raise KeyboardInterrupt from e
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        log(f"    case {case.case_id} failed at iteration {iterations}: {tb}", file=sys.stderr)
        return judged(base, _outcomes.failure(tb, iterations), iterations=iterations,
                      wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0,
                      attempts=1)
    _notify(views, "close", True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if result is None:  # rate curve
        return judged(base, _outcomes.finished(), wall_time_s=wall, cpu_time_s=cpu, attempts=1)
    return judged(base, _outcomes.judge_result(result), energy_j=float(result.energy_j),
                  iterations=int(result.iterations), wall_time_s=wall, cpu_time_s=cpu,
                  attempts=1)


# ---------------------------------------------------------------------------- a study

def list_studies(out: Path) -> int:
    """Print every study (the bundled ``pipeline/studies/*.toml``, then those in ``out``),
    its case count, how many of its cases are archived (complete, in its folder) or
    partial, how many more are archived in another study's folder (``elsewhere``: reused
    by the next run, not recomputed), and the outcomes of its archived cases
    (:mod:`pipeline.study.outcomes`, e.g. ``6 converged, 2 not converged``).  Returns 0, or 2 if
    a study file is invalid (reported, the listing goes on)."""
    from pipeline.study.load import STUDIES_DIR, load_study

    out = Path(out)
    rc = 0
    rows = []
    seen = set()

    def row(study):
        cases = expand_study(study)
        done, rejected, outs = _folder_state([c.path(out) for c in cases])
        part = sum(_archive.partial_path(c.path(out)).is_file() for c in cases)
        other = sum(not c.path(out).is_file() and find_archived(c, out, reject=False) is not None
                    for c in cases)
        return (study.name, study.kind, len(cases), done, part, rejected, other, outs,
                sweep_text(study), study.title)

    for toml in sorted(STUDIES_DIR.glob("*.toml")):
        try:
            study = load_study(str(toml))
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            rc = 2
            continue
        seen.add(study.name)
        rows.append(row(study))
    if out.is_dir():
        for d in sorted(p for p in out.iterdir() if p.is_dir() and p.name not in seen):
            if d.name.startswith("."):
                continue
            log = _run_log(d)
            study = _study_of(d.name, log)
            if study is not None:  # a study run by path, whose file is still there
                rows.append(row(study))
                continue
            done, rejected, outs = _folder_state(sorted(d.glob("*.mcap")))
            part = len(list(d.glob("*.mcap" + _archive.PARTIAL_SUFFIX)))
            if done or part or rejected:
                src = log.get("source")
                rows.append((d.name, str(log.get("kind", "?")), None, done, part, rejected, "-",
                             outs, "-", f"(study file {src} not found)" if src
                             else "(no study file)"))
    w = max([len("outcomes")] + [len(r[7]) for r in rows])
    wk = max([len("kind")] + [len(r[1]) for r in rows])
    ws = max([len("sweep")] + [len(r[8]) for r in rows])
    print(f"{'study':<16} {'kind':<{wk}} {'cases':>5} {'archived':>8} {'partial':>7} {'rejected':>8} "
          f"{'elsewhere':>9}  {'outcomes':<{w}}  {'sweep':<{ws}}  title")
    for name, kind, n, done, part, rejected, other, outs, sweep, title in rows:
        print(f"{name:<16} {kind:<{wk}} {'-' if n is None else n:>5} {done:>8} {part:>7} {rejected:>8} "
              f"{other:>9}  {outs:<{w}}  {sweep:<{ws}}  {title}")
    return rc


def _run_log(folder: Path) -> dict:
    """The folder's ``run.json`` (sweep.py), or {} if it is absent or unreadable."""
    import json

    try:
        doc = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _study_of(name: str, log: dict):
    """The study a folder was run from, by the ``source`` its run.json names (a study run by
    path), if that file still loads as a study of this name; else None."""
    from pipeline.study.load import load_study

    src = log.get("source")
    if not isinstance(src, str) or not Path(src).is_file():
        return None
    try:
        study = load_study(src)
    except ConfigError:
        return None
    return study if study.name == name else None


def sweep_text(study) -> str:
    """The axes of an SCA or deployments study and their sizes, e.g. ``4 techniques x 3
    Q_mbit x 5 solver.N_headroom`` (``... x 20 deployments``); ``-`` for a study without
    cases to sweep (map, rate)."""
    if study.kind not in ("sca", "deployments"):
        return "-"
    n = len(study.techniques)
    dep = ([f"{study.deployments.count} deployments"] if study.kind == "deployments" else [])
    return " x ".join([f"{n} technique{'s' if n != 1 else ''}", f"{len(study.Q_mbit)} Q_mbit"]
                      + [f"{len(v)} {k}" for k, v in study.axes] + dep)


def _folder_state(paths) -> tuple[int, int, str]:
    """(archived, rejected, outcomes) of the archive paths of one study folder, each file read
    and verified once (:func:`pipeline.store.archive.read_verified`): archived = verified; rejected
    = present but failing verification (corrupt, or not the case its name says), plus files a
    run already moved aside (``NAME.rejected``); outcomes of the archived ones, e.g. ``6
    converged, 2 not converged`` (``-`` if none).  Reads only."""
    done = rejected = 0
    got = []
    for p in paths:
        p = Path(p)
        if Path(str(p) + REJECTED_SUFFIX).is_file():
            rejected += 1
        if not p.is_file():
            continue
        try:
            _meta, res = _archive.read_verified(p)
        except _archive.ArchiveError:
            rejected += 1
            continue
        done += 1
        got.append((_outcomes.finished() if res is None else _outcomes.judge_result(res)).outcome)
    n = _outcomes.counts(got)
    return done, rejected, ", ".join(f"{k} {_outcomes.TEXT[o]}" for o, k in n.items() if k) or "-"
