"""``python -m pipeline list``: every study, its cases, and how many of them are archived
(here, partial, in another study's folder) with their outcomes.  Reads only: the study files,
``run.json`` and the archives (through :class:`pipeline.store.casestore.CaseStore`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pipeline.store import archive as _archive
from pipeline.store.casestore import REJECTED_SUFFIX, RUN_LOG, CaseStore
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import expand_study
from pipeline.study.schema import ConfigError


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
    store = CaseStore(out)

    def row(study):
        cases = expand_study(study)
        done, rejected, outs = _folder_state([c.path(out) for c in cases])
        part = sum(_archive.partial_path(c.path(out)).is_file() for c in cases)
        other = sum(
            not c.path(out).is_file() and store.find(c, reject=False) is not None for c in cases
        )
        return (
            study.name,
            study.kind,
            len(cases),
            done,
            part,
            rejected,
            other,
            outs,
            sweep_text(study),
            study.title,
        )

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
                rows.append(
                    (
                        d.name,
                        str(log.get("kind", "?")),
                        None,
                        done,
                        part,
                        rejected,
                        "-",
                        outs,
                        "-",
                        f"(study file {src} not found)" if src else "(no study file)",
                    )
                )
    w = max([len("outcomes")] + [len(r[7]) for r in rows])
    wk = max([len("kind")] + [len(r[1]) for r in rows])
    ws = max([len("sweep")] + [len(r[8]) for r in rows])
    print(
        f"{'study':<16} {'kind':<{wk}} {'cases':>5} {'archived':>8} {'partial':>7} {'rejected':>8} "
        f"{'elsewhere':>9}  {'outcomes':<{w}}  {'sweep':<{ws}}  title"
    )
    for name, kind, n, done, part, rejected, other, outs, sweep, title in rows:
        print(
            f"{name:<16} {kind:<{wk}} {'-' if n is None else n:>5} {done:>8} {part:>7} "
            f"{rejected:>8} {other:>9}  {outs:<{w}}  {sweep:<{ws}}  {title}"
        )
    return rc


def _run_log(folder: Path) -> dict:
    """The folder's ``run.json`` (written by run/sweep.py), or {} if absent or unreadable."""
    try:
        doc = json.loads((folder / RUN_LOG).read_text(encoding="utf-8"))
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
    dep = [f"{study.deployments.count} deployments"] if study.kind == "deployments" else []
    text = " x ".join(
        [f"{n} technique{'s' if n != 1 else ''}", f"{len(study.Q_mbit)} Q_mbit"]
        + [f"{len(v)} {k}" for k, v in study.axes]
        + dep
    )
    if study.reliability is not None:  # each case a search (its steps are more archives)
        text += f", each searched to P(Q met) >= {study.reliability.target:g}"
    return text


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
