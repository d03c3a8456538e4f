"""Sweeps: the cases of one or more studies, each distinct case computed once (``run all``).

:func:`run_studies` plans the work (:func:`plan`: one item per distinct case id, the first
study that has it computes it, the others get a hard link), runs it one case after another in
this process (``jobs`` 1) or on dask.distributed (:mod:`pipeline.run.executor`: an embedded
LocalCluster of ``jobs`` workers, or a running scheduler), longest first
(:func:`estimated_cost_s`), shows a progress bar per study (:mod:`pipeline.run.progress`, fed by
an observer of every Iterate, here or on the workers) and writes ``<out>/<study>/run.json``
for each study.  One case is :func:`pipeline.run.runner.run_case`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.run.runner import (
    Outcome,
    check_case,
    default_stage,
    run_case,
    sigint_deferred,
    stage_fingerprint,
)
from pipeline.store import archive as _archive
from pipeline.store import safeio
from pipeline.store.casestore import RUN_LOG, CaseStore
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case, expand_study, q_tag
from pipeline.study.jsonvalues import plain
from pipeline.study.schema import ConfigError, Study
from pipeline.study.stage import Stage
from pipeline.study.techniques import REGISTRY

# ---------------------------------------------------------------------------- sweeps


def _write_run_log(
    out: Path,
    study: Study,
    outcomes: list[Outcome],
    interrupted: bool,
    n_cases: int,
    searches: list[dict] | None = None,
) -> None:
    """``<out>/<study>/run.json``, atomically (:mod:`pipeline.store.safeio`).  ``all_converged``
    only when every one of the study's ``n_cases`` cases has an outcome and converged (and,
    with ``[reliability]``, every search ended ``reliable``; ``searches``: their records,
    :func:`pipeline.run.reliability.search_record`)."""
    complete = len(outcomes) == n_cases and not interrupted
    src = Path(study.source)
    source = str(src.resolve()) if src.is_file() else study.source  # list finds it from anywhere
    doc = {
        "study": study.name,
        "source": source,
        "kind": study.kind,
        "title": study.title,
        "interrupted": interrupted,
        "complete": complete,
        "cases_with_outcome": len(outcomes),
        "cases_in_study": n_cases,
        "all_converged": complete
        and all(o.ok for o in outcomes)
        and all(x["outcome"] == _outcomes.RELIABLE for x in searches or []),
        "outcomes": _outcomes.counts(o.outcome for o in outcomes),
        "cases": [dict(o.__dict__, outcome_text=o.outcome_text) for o in outcomes],
    }
    if searches is not None:
        doc["searches"] = searches
    safeio.atomic_write_text(out / study.name / RUN_LOG, json.dumps(plain(doc), indent=1), root=out)


def _fmt(o: Outcome) -> str:
    """A finished case in one line: its outcome in words, how it was obtained, E_tot [J] and
    the time to compute it [s], e.g. ``solver stopped (InsufficientProgress) at iteration 0
    [computed]: E = 2.3e+10 J, 0.41 s``."""
    nums = ", ".join(
        x
        for x in (
            f"E = {o.energy_j:.6g} J" if o.energy_j is not None else "",
            f"{o.wall_time_s:.2f} s" if o.obtained == _outcomes.COMPUTED and o.wall_time_s else "",
        )
        if x
    )
    if o.obtained == _outcomes.BUSY:
        return f"busy: {o.message}"
    return f"{o.message} [{o.origin or o.obtained}]" + (f": {nums}" if nums else "")


#: Monte Carlo cost of the Fig. 2 curve per position and draw [s] (13 s for 51 x 2000)
_RATE_COST_S = 1.3e-4


def estimated_cost_s(case: Case) -> float:
    """Estimated wall time of a case [s] (for scheduling, longest first)."""
    if case.kind == "rate":
        assert case.rate_study is not None  # a rate case carries its study
        rc = case.rate_study.rate
        return _RATE_COST_S * rc.points * rc.draws
    return REGISTRY[case.technique].cost_weight * (10.0 + case.Q_mbit)


@dataclass
class _Work:
    """One distinct case id: ``case`` is computed (in the first study that has it), each of
    ``aliases`` (the same case id in other studies) is linked to its archive."""

    case: Case
    aliases: list = field(default_factory=list)


def plan(studies: list[Study], parallel: bool) -> tuple[dict, list[_Work]]:
    """The cases of each study (name -> cases, study order) and the distinct work items:
    study order when run one after another, longest first (estimated) when ``parallel``."""
    per_study: dict[str, list[Case]] = {}
    work: dict[str, _Work] = {}
    for st in studies:
        cases: list[Case] = []
        for c in expand_study(st):
            if any(x.case_id == c.case_id for x in cases):
                continue  # a Q listed twice
            cases.append(c)
            if c.case_id in work:
                work[c.case_id].aliases.append(c)
            else:
                work[c.case_id] = _Work(c)
        per_study[st.name] = cases
    items = list(work.values())
    if parallel:
        items.sort(key=lambda w: -estimated_cost_s(w.case))  # stable: ties keep study order
    return per_study, items


def _alias_outcome(primary: Outcome, alias: Case, store: CaseStore, force: bool) -> Outcome:
    """Outcome of ``alias`` once its primary case is done: hard-link the primary's archive
    into the alias's study folder (re-link after a recompute under ``force``)."""
    out = store.out
    dst = alias.path(out)
    src = Path(primary.archive)
    same: dict[str, Any] = dict(
        case_id=alias.case_id,
        technique=alias.technique,
        Q_mbit=alias.Q_mbit,
        archive=str(dst),
        wall_time_s=0.0,
        cpu_time_s=0.0,
    )
    if (
        primary.obtained == _outcomes.BUSY
        or primary.outcome == _outcomes.FAILED
        or not src.is_file()
    ):
        return dataclasses.replace(primary, **same)
    try:
        obtained, origin = store.share(src, alias, force)
    except OSError as e:  # its archive cannot be linked there: this study's case only
        return Outcome.crashed(alias, out, e)
    return dataclasses.replace(primary, **same, obtained=obtained, origin=origin)


def default_jobs() -> int:
    """Worker processes when --jobs is not given: the cores this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


def run_study(
    study: Study,
    out: Path,
    force: bool = False,
    jobs: int | None = None,
    rerun: str = "save",
    rerun_url: str | None = None,
    progress_stream=None,
    scheduler: str | None = None,
    stage: Stage | None = None,
) -> int:
    """Run every case of ``study`` into ``<out>/<study>/`` (``python -m pipeline run``).

    A case archived anywhere under ``out`` by the running code is reused, not recomputed
    (:class:`pipeline.store.casestore.CaseStore`), unless ``force``.

    Parameters
    ----------
    study : pipeline.study.schema.Study
        A validated study (:func:`pipeline.study.load.load_study`).
    out : path-like
        The artifact root (``--out``); nothing is written outside it.
    force : bool, default False
        Recompute every case even where a current archive exists.
    jobs : int or None
        Dask worker processes of an embedded LocalCluster; None or 1: one case after
        another in this process.
    rerun : {"save", "spawn", "connect", "serve", "off"}, default "save"
        The live view's sink (:data:`pipeline.run.RERUN_SINKS`): an ``.rrd`` beside each
        archive, a local viewer, a running viewer at ``rerun_url``, a web viewer on
        127.0.0.1 (started here; the workers connect to it), or none.
    rerun_url : str or None
        The viewer of ``connect``.
    progress_stream : file-like or None
        Where the progress bars go (stderr).
    scheduler : str or None
        The address (``tcp://host:port``) of a running Dask scheduler instead of ``jobs``.
    stage : callable or None
        ``stage(technique, scenario, Q_mbit [Mbit], options)``, the generator of Iterates and
        one Result that computes a case (:mod:`pipeline.study.stage`), sent to every worker;
        None for the technique registry's (:func:`pipeline.run.runner.default_stage`).  The
        steps of a reliability search after step 0 are called with ``start=`` (the plan
        their SCA starts from) as well.

    Returns
    -------
    int
        The exit code: 0 every case converged to a feasible result, 1 some case did not
        (not converged, solver stopped, infeasible, failed, or busy in another run), 130
        interrupted (Ctrl-C; finished cases stay archived).

    Raises
    ------
    pipeline.study.schema.ConfigError
        Bad input found before anything is written (a no-fly zone that encloses a UE, a
        live-view sink that cannot start).
    OSError
        A scheduler that does not answer, or has no worker in time.
    """
    return run_studies(
        [study], out, force, jobs, rerun, rerun_url, progress_stream, scheduler, stage=stage
    )


def run_studies(
    studies: list[Study],
    out: Path,
    force: bool = False,
    jobs: int | None = None,
    rerun: str = "save",
    rerun_url: str | None = None,
    progress_stream=None,
    scheduler: str | None = None,
    wait_workers_s: float | None = None,
    stage: Stage | None = None,
    cluster=None,
) -> int:
    """Run the cases of several studies, each distinct case id once (``run all``).

    Each case is computed in the first study that has it and hard-linked into the others, so
    every ``<out>/<study>/`` holds all archives of its study; a case archived anywhere under
    ``out`` is reused, not recomputed, unless ``force``.  With ``jobs`` > 1 (an embedded
    LocalCluster, capped at the number of distinct cases) or a ``scheduler`` address
    (:mod:`pipeline.run.executor`) the longest cases (estimated) start first.  A progress bar per
    study goes to ``progress_stream`` (stderr).  A scheduler that does not answer is an
    OSError (exit 1), raised before anything is written, and so is one that has no worker
    after ``wait_workers_s`` (default :data:`pipeline.run.executor.WAIT_WORKERS_S`).
    Returns 0 (every case converged to a feasible result), 1 (some case did not: not
    converged, solver stopped, infeasible, failed, or still busy in another run; also when
    read from a reused archive) or 130 (Ctrl-C); bad input raises
    :class:`pipeline.study.schema.ConfigError` before anything is written.  ``stage``:
    the function that computes a case, passed to every worker (None: the registry's,
    :func:`pipeline.run.runner.default_stage`).  ``cluster``: a
    :class:`pipeline.run.executor.JobQueueSpec` instead of ``jobs`` and ``scheduler``: the
    cases run on batch jobs (Slurm) of a dask-jobqueue cluster started here before anything
    else is written (no more jobs than distinct cases; an OSError, exit 1, when none starts
    within ``wait_workers_s``) and cancelled at the end, on an error and on Ctrl-C.
    """
    from pipeline.run.progress import Progress

    out = Path(out)
    jobs = 1 if jobs is None else max(int(jobs), 1)
    stage = stage if stage is not None else default_stage()
    # the archives this run serves and links carry its stage's code fingerprint
    store = CaseStore(out, fingerprint=stage_fingerprint(stage))
    # bad input raises ConfigError here, before anything is written (the study checks ran
    # when the studies were loaded)
    remote = scheduler is not None or cluster is not None  # not the embedded cluster
    per_study, work = plan(studies, parallel=jobs > 1 or remote)
    sources = {st.name: st.source for st in studies}
    memo: dict = {}
    for w in work:
        check_case(w.case, sources[w.case.study], memo)
    n_cases = sum(len(c) for c in per_study.values())
    capped = jobs > len(work) > 1
    jobs = max(min(jobs, len(work)), 1)  # no more workers than distinct cases
    session = None
    if remote or (jobs > 1 and len(work) > 1):
        from pipeline.run.executor import WAIT_WORKERS_S, DaskSession, open_client, open_jobqueue

        # a scheduler is connected to (a batch cluster started) before anything else is
        # written (an OSError if it does not answer); an embedded cluster starts with the
        # first case that is not archived
        wait = WAIT_WORKERS_S if wait_workers_s is None else wait_workers_s
        if cluster is not None:
            n_jobs = max(min(cluster.jobs, len(work)), 1)  # no more jobs than distinct cases
            session = open_jobqueue(dataclasses.replace(cluster, jobs=n_jobs), out, wait)
        elif scheduler:
            session = open_client(jobs, scheduler, wait)
        else:
            session = DaskSession(lazy=jobs)
    live = None
    if rerun != "off":
        from pipeline.run.live import LiveSession

        try:
            live = LiveSession(rerun, rerun_url)
        except ValueError as e:
            if session is not None:
                session.close()
            raise ConfigError(str(e)) from None
    if cluster is not None and session is not None:
        par = f" ({session.where})"
    elif scheduler is not None and session is not None:
        par = f" (Dask scheduler {scheduler}, {session.threads()} worker threads now)"
    else:
        par = f" ({jobs} jobs{', one per distinct case' if capped else ''})" if jobs > 1 else ""
    if len(studies) == 1:
        print(
            f"study {studies[0].name}: {n_cases} cases -> {out / studies[0].name}{par}", flush=True
        )
    else:
        print(
            f"{len(studies)} studies: {n_cases} cases, {len(work)} distinct -> {out}{par}",
            flush=True,
        )
    bar = Progress(
        {name: [(c.case_id, c.label()) for c in cases] for name, cases in per_study.items()},
        stream=progress_stream,
    )
    results: dict[tuple, Outcome] = {}  # (study, case id) -> outcome
    n_done, n_work = [0], [len(work)]
    from pipeline.run.reliability import Searches

    searches = Searches(studies, per_study, out, force, live, log=bar.result_line_to)

    all_work = list(work)  # with the steps that searches add
    known = {(c.study, c.case_id) for cs in per_study.values() for c in cs}

    def finished(w: _Work, o: Outcome) -> None:
        """Record the outcome of ``w`` (and link its aliases)."""
        results[(w.case.study, w.case.case_id)] = o
        for a in w.aliases:
            results[(a.study, a.case_id)] = _alias_outcome(o, a, store, force)
        n_done[0] += 1
        bar.event(("done", w.case.case_id))
        where = f"{w.case.study}: " if len(studies) > 1 else ""
        also = f" (also {', '.join(a.study for a in w.aliases)})" if w.aliases else ""
        bar.result_line(
            f"[{n_done[0]}/{n_work[0]}] {where}{w.case.label()} {w.case.case_id} {_fmt(o)}{also}"
        )

    def advance(w: _Work) -> list[_Work]:
        """The next steps of the reliability searches that waited for ``w`` (finished): it
        may verify a step (pipeline/run/reliability.py), so it runs outside the deferral of
        Ctrl-C that archiving a case has."""
        more = []
        for c in (w.case, *w.aliases):
            for nc in searches.on_finished(c, results[(c.study, c.case_id)]):
                if (nc.study, nc.case_id) not in known:  # a step revisited is one case
                    known.add((nc.study, nc.case_id))
                    per_study[nc.study].append(nc)
                    all_work.append(_Work(nc))
                bar.add(nc.study, nc.case_id, nc.label())
                more.append(_Work(nc))
        n_work[0] += len(more)
        return more

    interrupted = False
    stopped = ""  # why a --cluster run stopped without workers (executor.NoWorkers)
    try:
        if session is not None:
            from pipeline.run.executor import run_on_dask

            run_on_dask(
                work,
                out,
                force,
                session,
                live,
                bar,
                finished,
                estimated_cost_s,
                stage=stage,
                advance=advance,
            )
        else:
            from collections import deque

            from pipeline.run.progress import ProgressObserver

            queue = deque(work)
            while queue:
                w = queue.popleft()
                try:
                    o = run_case(
                        w.case,
                        out,
                        force=force,
                        live=live,
                        progress=ProgressObserver(w.case.case_id, bar.event),
                        stage=stage,
                        fingerprint=store.fingerprint,
                    )
                except Exception as e:  # e.g. OSError writing its archive: this case only,
                    o = Outcome.crashed(w.case, out, e)
                finished(w, o)
                queue.extend(advance(w))
    except KeyboardInterrupt:
        interrupted = True
        bar.close()
    except Exception as e:
        from pipeline.run.executor import NoWorkers

        if not isinstance(e, NoWorkers):
            raise
        interrupted, stopped = True, str(e)
        bar.close()
    finally:
        # a (second) Ctrl-C waits until the cluster is stopped and every run.json written;
        # after a first one it is dropped: the run is stopping already
        with sigint_deferred(act=not interrupted):
            if session is not None:
                session.close(fast=interrupted)
            searches.close()
            bar.close()
            if live is not None:
                live.close()
            not_ok: dict[
                str, tuple
            ] = {}  # case id -> (outcome, studies): every case that did not converge
            outs_of = {}
            for st in studies:
                outs_of[st.name] = outs = [
                    results[(st.name, c.case_id)]
                    for c in per_study[st.name]
                    if (st.name, c.case_id) in results
                ]
                for o in outs:
                    if not o.ok:
                        not_ok.setdefault(o.case_id, (o, []))[1].append(st.name)
                if per_study[st.name]:
                    _write_run_log(
                        out,
                        st,
                        outs,
                        interrupted,
                        len(per_study[st.name]),
                        searches.record(st.name) if st.reliability is not None else None,
                    )
    for name, outs in outs_of.items():
        if outs:
            print(f"study {name}: {_count_line(outs)}")
    unreliable = []
    for st in studies:
        if st.reliability is None:
            continue
        found = searches.of_study(st.name)
        n = _outcomes.counts((x.outcome for x in found), _outcomes.SEARCH_OUTCOMES)
        left = searches.unfinished(st.name)
        parts = [f"{k} {_outcomes.SEARCH_TEXT[o]}" for o, k in n.items() if k]
        print(
            f"study {st.name}: searches: " + ", ".join(parts + [f"{left} unfinished"] * bool(left))
        )
        unreliable += [(st.name, x) for x in found if not x.ok]
    for name, x in unreliable:
        print(
            f"{x.outcome.upper()} {x.base.label()} {x.base.case_id} ({name}): {x.text()}",
            file=sys.stderr,
        )
    for o, names in not_ok.values():
        print(
            f"{(o.outcome or o.obtained).upper()} {o.technique} Q={q_tag(o.Q_mbit)} "
            f"{o.case_id} ({', '.join(names)}): {o.message}",
            file=sys.stderr,
        )
    if interrupted:
        if stopped:
            print(f"error: {stopped}", file=sys.stderr)
        print(_interrupted_line(all_work, results, out, force), file=sys.stderr)
        return 1 if stopped else 130
    return 1 if not_ok or unreliable else 0


def _interrupted_line(work: list, results: dict, out: Path, force: bool = False) -> str:
    """What a Ctrl-C left, read from the disk after the workers stopped: the cases archived
    (a finished archive in the folder of the study that computed it; with ``force``, only
    those this run finished: an older archive is not this run's), the ones without an
    outcome (computed by the next run), and the ``.partial`` files that exist (a case
    interrupted while writing; with Dask, a case not started leaves none)."""
    done = {cid for _, cid in results}
    archived = sum(
        w.case.path(out).is_file() and (not force or w.case.case_id in done) for w in work
    )
    left = [w for w in work if w.case.case_id not in done]
    partials = [p for p in (_archive.partial_path(w.case.path(out)) for w in left) if p.exists()]
    named = ", ".join(str(p) for p in partials[:3]) + (" ..." if len(partials) > 3 else "")
    kept = f"; left as .partial: {named}" if partials else ""
    return (
        f"interrupted: {archived} of {len(work)} case(s) archived, {len(left)} without an "
        f"outcome are computed by the next run{kept}"
    )


def _count_line(outs: list[Outcome]) -> str:
    """Cases per outcome, e.g. ``34 converged, 2 not converged``."""
    n = _outcomes.counts(o.outcome for o in outs)
    busy = sum(o.obtained == _outcomes.BUSY for o in outs)
    return ", ".join(
        [f"{k} {_outcomes.TEXT[o]}" for o, k in n.items() if k] + ([f"{busy} busy"] if busy else [])
    )
