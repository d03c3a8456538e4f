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
in :mod:`pipeline.run.sweep`; the ``list`` table is :mod:`pipeline.report.listing`.
"""

from __future__ import annotations

import signal
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.model.power import reference_values
from pipeline.store import archive as _archive
from pipeline.store import provenance as _provenance
from pipeline.store import safeio
from pipeline.store.casestore import Busy, CaseStore, Claim, Found
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case
from pipeline.study.schema import ConfigError
from pipeline.study.stage import Result, Stage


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

    key = (
        repr(case.scenario),
        repr(case.solver),
        case.Q_mbit if case.solver.initial != "paper" else None,
    )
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
        return (
            self.obtained
            if self.outcome is None
            else _outcomes.TEXT.get(self.outcome, self.obtained)
        )

    @classmethod
    def judged(
        cls,
        base: dict,
        verdict: _outcomes.Verdict,
        obtained: str = _outcomes.COMPUTED,
        origin: str = "",
        **numbers,
    ) -> Outcome:
        """The Outcome of a case (``base``: :func:`case_base`) judged ``verdict``;
        ``numbers``: energy_j, iterations, wall_time_s, cpu_time_s, attempts."""
        return cls(
            **base,
            outcome=verdict.outcome,
            obtained=obtained,
            message=verdict.detail(),
            origin=origin,
            solver_status=verdict.solver_status,
            violations=dict(verdict.violations),
            **numbers,
        )

    @classmethod
    def busy(cls, base: dict, message: str) -> Outcome:
        """Another process computes the case and we did not wait: no outcome yet."""
        return cls(**base, outcome=None, obtained=_outcomes.BUSY, message=message)

    @classmethod
    def crashed(cls, c: Case, out: Path, e: Exception) -> Outcome:
        """The ``failed`` outcome of a case whose run raised ``e`` outside the stage (its
        archive could not be written): the sweep goes on with the next case."""
        return cls.judged(case_base(c, c.path(out)), _outcomes.failure(f"{type(e).__name__}: {e}"))

    @classmethod
    def archived(cls, case: Case, found: Found) -> Outcome:
        """The outcome of ``case`` from its finished, verified archive (``found``): that of
        the stored result (a rate curve: finished), obtained as ``found`` says."""
        base = case_base(case, found.path)
        res = found.result
        if res is None:  # rate curve
            return cls.judged(base, _outcomes.finished(), found.obtained, found.origin)
        return cls.judged(
            base,
            _outcomes.judge_result(res),
            found.obtained,
            found.origin,
            energy_j=float(res.energy_j),
            iterations=int(res.iterations),
        )


def case_base(case: Case, path: Path) -> dict:
    """The identifying fields of an :class:`Outcome` of ``case`` with its archive at ``path``."""
    return dict(
        case_id=case.case_id, technique=case.technique, Q_mbit=case.Q_mbit, archive=str(path)
    )


def stage_fingerprint(stage: Stage) -> str:
    """The code fingerprint of the archives ``stage`` computes
    (:func:`pipeline.store.provenance.stage_fingerprint`): the running code's for the
    registry's dispatch, another for any other stage function."""
    from pipeline import solvers

    return _provenance.stage_fingerprint(stage, registry=stage is solvers.DISPATCH)


def archive_fingerprint(case: Case, stage_fp: str) -> str:
    """The code fingerprint that the archive of ``case`` carries in a run whose stage has
    fingerprint ``stage_fp``: that one, but the running code's for a rate curve (computed by
    ``solvers.ratecurve`` whatever the stage)."""
    return _provenance.code_fingerprint() if case.kind == "rate" else stage_fp


def default_stage() -> Stage:
    """The stage function of a run that names none: the technique registry's dispatch,
    :func:`pipeline.solvers.stage` (as it is when the run starts)."""
    from pipeline import solvers

    return solvers.stage


def _stage_records(case: Case, stage):
    if case.kind == "rate":
        from pipeline.solvers.ratecurve import rate_curve

        return rate_curve(case.rate_study)
    if case.start_plan is not None:  # a step of a reliability search: from the last plan
        return stage(
            case.technique, case.scenario, case.Q_vector, case.solver, start=case.start_plan
        )
    return stage(case.technique, case.scenario, case.Q_vector, case.solver)


def run_case(
    case: Case,
    out: Path,
    force: bool = False,
    live=None,
    argv=None,
    log=print,
    progress=None,
    stage: Stage | None = None,
    fingerprint: str | None = None,
) -> Outcome:
    """Run one case into its archive ``case.path(out)``, unless a finished archive of the
    same case id exists (and not ``force``): in this study's folder (obtained ``archived``)
    or in another study's folder under ``out`` (hard-linked here, ``linked``); either way
    the Outcome is that of the archived result.

    Concurrency: the case id is claimed first
    (:meth:`pipeline.store.casestore.CaseStore.obtain`).  If another process holds
    the claim, this blocks until the other process is done and then reuses its archive (or
    computes the case if it failed).
    ``live`` is a :class:`pipeline.run.live.LiveSession` or None; ``progress`` an extra observer
    (:class:`pipeline.run.progress.ProgressObserver`) or None.  KeyboardInterrupt propagates
    after the writer is closed (the ``.partial`` stays); any other exception fails the case.
    ``stage``: the function ``stage(technique, scenario, Q_mbit, options)`` that computes an
    SCA case (a generator of Iterates, then one Result: :mod:`pipeline.study.stage`); None
    for :func:`default_stage`.  ``fingerprint``: :func:`stage_fingerprint` of ``stage``, as the
    client of a run computed it once (a worker gets the client's); None computes it.  The
    archive carries :func:`archive_fingerprint` of it, and a reused archive must.
    """
    stage = stage if stage is not None else default_stage()
    fingerprint = archive_fingerprint(
        case, fingerprint if fingerprint is not None else stage_fingerprint(stage)
    )
    store = CaseStore(out, log, fingerprint)
    got = store.obtain(case, force)
    if isinstance(got, Busy):  # wait for the other process; what it made is fresh
        got = store.obtain(case, force, wait=True)
    if isinstance(got, Found):
        return Outcome.archived(case, got)
    assert isinstance(got, Claim)
    try:
        path = case.path(out)
        return _compute(
            case, out, path, case_base(case, path), live, argv, log, progress, stage, fingerprint
        )
    finally:
        got.release()


def _notify(views, method: str, *args) -> None:
    """Call ``method`` of every view (an Observer other than the archive writer); an error of
    a view is one warning and never fails the case (docs/design.md section 4)."""
    import warnings

    for v in views:
        try:
            getattr(v, method)(*args)
        except Exception as e:  # a view's failure of any kind
            warnings.warn(
                f"{type(v).__name__}.{method} failed: {type(e).__name__}: {e}",
                RuntimeWarning,
                stacklevel=2,
            )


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


def _compute(case, out, path, base, live, argv, log, progress, stage, fingerprint) -> Outcome:
    with _SigintSeen() as sigint:
        return _compute_watched(
            case, out, path, base, live, argv, log, progress, stage, fingerprint, sigint
        )


def _compute_watched(
    case, out, path, base, live, argv, log, progress, stage, fingerprint, sigint
) -> Outcome:
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        # the subproblem formulation that computed it (also in the case's solver options)
        prov = dict(
            _provenance.provenance(argv),
            code_fingerprint=fingerprint,
            model=reference_values(case.scenario),
            solver_backend=case.solver.backend,
        )
        writer = _archive.ArchiveWriter(
            path, case.meta(), case.scenario.to_dict(), prov, kind=case.kind, root=out
        )
    except _archive.ArchiveBusy as e:
        return Outcome.busy(base, str(e))
    viewer = live.observer(case, path) if live is not None else None
    if getattr(viewer, "rrd", None) is None:  # no .rrd this time: drop an interrupted one's
        try:  # .partial (we hold the case's claim)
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
            curve = _stage_records(case, stage)
            writer.on_rate_curve(curve)
        else:
            for rec in _stage_records(case, stage):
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
        return Outcome.judged(
            base,
            _outcomes.failure(tb, iterations),
            iterations=iterations,
            wall_time_s=time.perf_counter() - t0,
            cpu_time_s=time.process_time() - c0,
            attempts=1,
        )
    _notify(views, "close", True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if result is None:  # rate curve
        return Outcome.judged(
            base, _outcomes.finished(), wall_time_s=wall, cpu_time_s=cpu, attempts=1
        )
    return Outcome.judged(
        base,
        _outcomes.judge_result(result),
        energy_j=float(result.energy_j),
        iterations=int(result.iterations),
        wall_time_s=wall,
        cpu_time_s=cpu,
        attempts=1,
    )


# ---------------------------------------------------------------------------- a study
