"""Figures after a run (``python -m pipeline run``): each study's figures, redrawn only when
its archives changed (stamp ``<out>/<study>/figures.json``), and Fig. 2 in numbers.

Reads archives only (:mod:`pipeline.store.archive`, :mod:`pipeline.study.cases`); the sweep
that made them knows nothing of figures.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pipeline.report.build import draw_study
from pipeline.report.fig2 import curve_summary, draw_fig2
from pipeline.report.style import keep_cache_under
from pipeline.store import archive as _archive
from pipeline.store import safeio
from pipeline.store.casestore import RUN_LOG
from pipeline.study.cases import expand_study
from pipeline.study.schema import Study

FIGURES_STAMP = "figures.json"


def _archive_state(out: Path, study: Study) -> list:
    """What a study's figures depend on: (file name, inode, size, mtime_ns) of each of its
    archives (None where missing) and the study file's mtime_ns."""
    rows = []
    paths = [c.path(out) for c in expand_study(study)]
    if study.reliability is not None:  # its searches' steps and verifications too
        folder = out / study.name
        paths = sorted(set(paths) | set(folder.glob("*.mcap")) | set(folder.glob("verify/*.mcap")))
    for p in paths:
        try:
            st = p.stat()
            rows.append([p.name, st.st_ino, st.st_size, st.st_mtime_ns])
        except OSError:
            rows.append([p.name, None])
    try:
        rows.append(["study file", Path(study.source).stat().st_mtime_ns])
    except OSError:
        pass
    if study.reliability is not None:  # what the searches made of them (the code's rule)
        try:
            doc = json.loads((out / study.name / RUN_LOG).read_text(encoding="utf-8"))
            rows.append(["searches", doc.get("searches")])
        except (OSError, json.JSONDecodeError):
            pass
    return rows


def draw_figures(
    studies: list[Study], out: Path, redraw: bool = False, overridden: bool = False
) -> int:
    """Draw each study's figure(s) with :func:`pipeline.report.build.draw_study`; a rate
    study (Fig. 2) is drawn from its own archive with :func:`pipeline.report.fig2.draw_fig2`.

    A study whose archives (and study file) are unchanged since its figures were last drawn,
    and whose figure files all exist, is not redrawn unless ``redraw`` (stamp:
    ``<out>/<study>/figures.json``).  ``draw_study`` gets the Study object,
    so a study changed by ``--set`` is drawn from its own cases; ``overridden`` then says so
    on stdout (the figure file has the study's usual name).  Returns 1 if drawing a figure
    raised, else 0.
    """
    out = Path(out)
    keep_cache_under(out)  # before matplotlib is first imported
    rc = 0
    for st in studies:
        stamp_path = out / st.name / FIGURES_STAMP
        state = _archive_state(out, st)
        if not redraw and stamp_path.is_file():
            try:
                old = json.loads(stamp_path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                old = {}
            if (
                old.get("state") == state
                and old.get("figures")
                and all(Path(f).is_file() for f in old["figures"])
            ):
                print(f"{st.name}: figures up to date ({', '.join(old['figures'])})")
                continue
        try:
            if st.kind == "rate":
                paths = _draw_fig2(st, out)
            elif st.kind == "deployments":
                paths = _draw_deployments(st, out)
            elif st.reliability is not None:
                paths = _draw_reliability(st, out)
            else:
                paths = draw_study(st, out)  # the Study itself: its cases, also after --set
        except Exception as e:  # a figure that cannot be drawn fails the command, not the data
            print(
                f"error: {st.name}: drawing its figure failed: {type(e).__name__}: "
                f"{' '.join(str(e).split())}",
                file=sys.stderr,
            )
            rc = 1
            continue
        paths = [str(p) for p in (paths or [])]
        if paths:
            note = " (with the --set changes)" if overridden else ""
            print(f"{st.name}: drew {', '.join(paths)}{note}")
            safeio.atomic_write_text(
                stamp_path, json.dumps({"state": state, "figures": paths}, indent=1), root=out
            )
        if st.kind == "rate":
            _print_rate_summary(st, out)
    return rc


def _draw_deployments(st: Study, out: Path) -> list:
    """The savings figures of a deployments study, its report section as
    ``<out>/<study>/summary.md`` (the same lines ``report`` puts in report.md) and the median
    savings on stdout."""
    from pipeline.report import deployment_savings as D

    de = D.load(st, out)
    paths = D.draw(de, out)
    safeio.atomic_write_text(
        out / st.name / "summary.md", "\n".join(D.section(de, paths, out)), root=out
    )
    if "no_irs" not in de.techniques:
        print(f"{st.name}: {D.NO_SAVINGS}")
    for (t, Q), m in D.medians(de).items() if "no_irs" in de.techniques else ():
        n = len(de.saving(t, Q))
        med = "-" if m is None else f"{100 * m:.2f} %"
        print(f"{st.name}: {t} Q={Q:g}: median saving vs no IRS {med} over {n} deployments")
    for line in D.ordering_lines(de):
        if line.startswith("- "):  # the bullet per Q, not the deployments that fail it
            print(f"{st.name}: {line[2:]}")
    return paths + [out / st.name / "summary.md"]


def _draw_reliability(st: Study, out: Path) -> list:
    """The figure of a study with ``[reliability]``, its report section as
    ``<out>/<study>/summary.md`` (the lines ``report`` puts in report.md) and its targets
    and ranking on stdout."""
    from pipeline.report import reliability as R

    d = R.load(st, out)
    paths = R.draw(d, out)
    safeio.atomic_write_text(
        out / st.name / "summary.md", "\n".join(R.section(d, paths, out)), root=out
    )
    for line in R.targets_lines(d) + R.ranking_lines(d):
        if line.strip():
            print(f"{st.name}: {line.lstrip('- ')}")
    return paths + [out / st.name / "summary.md"]


def _rate_archive(st: Study, out: Path):
    (case,) = expand_study(st)
    return _archive.read_archive(case.path(out))


def _draw_fig2(st: Study, out: Path) -> list:
    """Fig. 2 from this study's own archive (also right under --set, unlike a lookup by name)."""
    arch = _rate_archive(st, out)
    curve = {c: arch.rate_curve[c].to_numpy() for c in arch.rate_curve.columns}
    curve.update(arch.rate_info)
    return draw_fig2(curve, arch.scenario, out, name=st.name)


def _print_rate_summary(st: Study, out: Path) -> None:
    """Fig. 2 in numbers: closed form vs Monte Carlo, and the two E[C^2] options."""
    try:
        arch = _rate_archive(st, out)
    except _archive.ArchiveError as e:
        print(f"error: {e}", file=sys.stderr)
        return
    curve, info = arch.rate_curve, arch.rate_info
    s = curve_summary(curve)
    n = len(curve["uav_x_m"])
    mc_s = info.get("monte_carlo_time_s")
    per = f" in {mc_s / n:.3f} s/position" if isinstance(mc_s, float) else ""
    print(f"{st.name}: {n} positions, Monte Carlo {info.get('draws')} draws/position{per}")
    print(
        f"  closed form vs Monte Carlo: largest gap {100 * s['max_rel_gap_closed_vs_mc']:.3f} % "
        f"at x = {s['at_x_m']:g} m ({s['max_gap_in_stderr']:.1f} standard errors at most)"
    )
    print(
        "  E[C^2] exact vs paper: largest gap "
        f"{100 * s['max_rel_gap_exact_vs_paper_moment']:.2e} % "
        f"({s['max_abs_gap_exact_vs_paper_moment_mbps'] * 1e6:.0f} bit/s)"
    )
