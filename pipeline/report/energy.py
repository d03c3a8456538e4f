"""Fig. 7 (energy against data constraint), the energy table, and the convergence figure."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.report.sources import CaseData
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    HOLLOW_LABEL,
    TECHNIQUE_COLOR,
    TECHNIQUE_MARKER,
    TECHNIQUE_ORDER,
    TECHNIQUE_STYLE,
    pyplot,
    q_colors,
    q_label,
    save_figure,
    technique_label,
)
from pipeline.store import safeio
from pipeline.study.cases import axes_label, axes_value_text
from pipeline.study.outcomes import CONVERGED, TEXT

if TYPE_CHECKING:  # imported where a table is made: the figures alone do without it
    import pandas as pd


def _ordered(techniques) -> list[str]:
    ts = list(dict.fromkeys(techniques))
    return [t for t in TECHNIQUE_ORDER if t in ts] + [t for t in ts if t not in TECHNIQUE_ORDER]


#: hollow points of Fig. 7 farther than this factor from the converged energies do not set
#: the energy axis [-]
OFF_SCALE = 10.0


def draw_fig7(cases: list[CaseData], out: Path, name: str = "fig7") -> list[Path]:
    """Fig. 7: total energy E_tot [kJ] against the per-UE data constraint Q [Mbit], one line
    per technique through its converged, feasible cases (filled markers).  Any other case
    (not converged, solver stopped, infeasible: :mod:`pipeline.study.outcomes`) is a hollow marker
    off the line; report.md lists them under the figure.  The energy axis covers the
    converged cases and the hollow ones within a factor :data:`OFF_SCALE` of them: a solver
    that stopped at E_tot = 1e34 J would flatten every other point (it is listed, not
    drawn)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_IN, HEIGHT_IN), constrained_layout=True)
    any_hollow = False
    good = [c.result.energy_j / 1e3 for c in cases if c.ok]
    span = (min(good) / OFF_SCALE, max(good) * OFF_SCALE) if good else (-np.inf, np.inf)
    shown = []
    for t, axes, cs, col in _lines(cases):
        Q = np.array([c.Q_mbit for c in cs])
        E = np.array([c.result.energy_j for c in cs]) / 1e3
        ok = np.array([c.ok for c in cs], dtype=bool)
        mk = TECHNIQUE_MARKER.get(t, "o")
        line = technique_label(t) + (f", {axes_label(axes)}" if axes else "")
        if ok.any():
            ax.plot(
                Q[ok],
                E[ok],
                TECHNIQUE_STYLE.get(t, "-"),
                color=col,
                lw=1.0,
                marker=mk,
                ms=3.2,
                label=line,
            )
        if (~ok).any():
            any_hollow = True
            ax.plot(
                Q[~ok],
                E[~ok],
                mk,
                ls="none",
                ms=4.5,
                mfc="none",
                mec=col,
                mew=0.8,
                label=None if ok.any() else f"{line} (hollow)",
            )
        shown += [e for e, g in zip(E, ok, strict=True) if g or span[0] <= e <= span[1]]
    if any_hollow:
        ax.plot([], [], "o", ls="none", ms=4.5, mfc="none", mec="0.3", mew=0.8, label=HOLLOW_LABEL)
        if good:  # else every point is hollow: matplotlib's own range
            lo, hi = min(shown), max(shown)
            pad = 0.06 * (hi - lo) if hi > lo else 0.05 * abs(hi) + 1e-9
            ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel("UAV energy consumption [kJ]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=6.5, loc="upper left")
    return save_figure(fig, out, name)


def _lines(cases: list[CaseData]):
    """The curves of an energy-against-Q figure: one per technique and point of the study's
    other ``[sweep]`` axes, as (technique, axes, cases by ascending Q, colour).  The points
    of one technique share its colour, from dark (first) to light (last)."""
    from matplotlib.colors import to_rgb

    out = []
    for t in _ordered(c.technique for c in cases):
        points = list(dict.fromkeys(c.axes for c in cases if c.technique == t))
        base = np.array(to_rgb(TECHNIQUE_COLOR.get(t) or "0.2"))
        for i, axes in enumerate(points):
            mix = 0.6 * i / max(len(points) - 1, 1)  # towards white
            cs = sorted(
                (c for c in cases if c.technique == t and c.axes == axes), key=lambda c: c.Q_mbit
            )
            out.append((t, axes, cs, tuple(base + (1.0 - base) * mix)))
    return out


def swept_keys(cases: list[CaseData]) -> list[str]:
    """The study keys that tell ``cases`` apart besides technique and Q: the keys their
    studies sweep (in order of appearance), then every other ``scenario.X`` or ``solver.X``
    whose archived value differs between them (e.g. ``solver.discretization`` when the
    cases of fig7 and fig7_converged are tabulated together)."""
    keys = list(dict.fromkeys(k for c in cases for k, _ in c.axes))
    if cases:
        names = [f"scenario.{k}" for k in cases[0].scenario] + [
            f"solver.{k}" for k in (cases[0].archive.case.get("solver") or {})
        ]
        for k in names:
            if k not in keys and len({repr(c.value(k)) for c in cases}) > 1:
                keys.append(k)
    return keys


def energy_table(cases: list[CaseData]):
    """Long table, one row per distinct case (by case id): technique, Q [Mbit], E_tot [J],
    feasible, converged, iterations, status, outcome (:mod:`pipeline.study.outcomes` machine
    name) and outcome_detail (in words: which constraint is missed by how much, where the
    solver stopped), studies sharing it, case id."""
    import pandas as pd

    rows: dict[str, dict] = {}
    keys = swept_keys(cases)
    for c in cases:
        if c.case_id in rows:
            if c.study not in rows[c.case_id]["studies"].split(","):
                rows[c.case_id]["studies"] += f",{c.study}"
            continue
        r = c.result
        v = c.verdict
        rows[c.case_id] = {
            "technique": c.technique,
            "Q_mbit": c.Q_mbit,
            **{k: _cell(c.value(k)) for k in keys},
            "energy_j": float(r.energy_j),
            "feasible": bool(r.feasible),
            "converged": bool(r.converged),
            "iterations": int(r.iterations),
            "status": r.status,
            "outcome": v.outcome,
            "outcome_detail": v.detail(),
            "studies": c.study,
            "case_id": c.case_id,
        }
    df = pd.DataFrame(
        list(rows.values()),
        columns=[
            "technique",
            "Q_mbit",
            *keys,
            "energy_j",
            "feasible",
            "converged",
            "iterations",
            "status",
            "outcome",
            "outcome_detail",
            "studies",
            "case_id",
        ],
    )
    order = {t: i for i, t in enumerate(TECHNIQUE_ORDER)}
    if len(df):
        df = df.assign(_o=df["technique"].map(lambda t: order.get(t, 99)))
        df = df.sort_values(["_o", "technique", *keys, "Q_mbit"], kind="stable")
        df = df.drop(columns="_o").reset_index(drop=True)
    return df


def _cell(v):
    """A swept value as a table cell: numbers and strings as they are, points as text."""
    return v if isinstance(v, (int, float, str)) else axes_value_text(v)


def markdown_table(df) -> str:
    """Markdown pivot of :func:`energy_table`: rows Q [Mbit], columns technique, cells
    ``E_tot [J] (iterations)``; a case that did not converge to a feasible result has its
    outcome in the cell (e.g. ``not converged``) and, in the last column (``outcome``), in
    words; that column says ``all converged`` for a row without such a case."""
    if not len(df):
        return "(no archived cases)\n"
    techniques = _ordered(df["technique"])
    keys = [k for k in df.columns if k.startswith(("scenario.", "solver."))]
    head = (
        "| "
        + "".join(f"{k} | " for k in keys)
        + "Q [Mbit] | "
        + " | ".join(f"{technique_label(t)}: E_tot [J] (iterations)" for t in techniques)
        + " | outcome |"
    )
    lines = [head, "|" + "---:|" * (len(keys) + 1 + len(techniques)) + "---|"]
    for row in (
        df[keys + ["Q_mbit"]]
        .drop_duplicates()
        .sort_values(keys + ["Q_mbit"])
        .itertuples(index=False)
    ):
        *point, Q = row
        here = (
            df[(df[keys + ["Q_mbit"]] == list(row)).all(axis=1)] if keys else df[df["Q_mbit"] == Q]
        )
        cells, notes = [], []
        for t in techniques:
            r = here[here["technique"] == t]
            if not len(r):
                cells.append("-")
                continue
            r = r.iloc[0]
            cell = f"{r['energy_j']:.2f} ({r['iterations']})"
            if r["outcome"] != CONVERGED:
                cell += f" {TEXT[r['outcome']]}"
                notes.append(f"{technique_label(t)}: {r['outcome_detail']}")
            cells.append(cell)
        note = "; ".join(notes) if notes else "all converged"
        lines.append(
            "| "
            + "".join(f"{_text(v)} | " for v in point)
            + f"{Q:g} | "
            + " | ".join(cells)
            + f" | {note.replace('|', '/')} |"
        )
    return "\n".join(lines) + "\n"


def _text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def write_energy_table(cases: list[CaseData], out: Path) -> tuple[Path, Path, pd.DataFrame]:
    """``<out>/energy_table.csv`` (long, full precision) and ``<out>/energy_table.md``."""
    df = energy_table(cases)
    out = Path(out)
    csv = out / "energy_table.csv"
    md = out / "energy_table.md"
    safeio.atomic_write_text(csv, df.to_csv(index=False, float_format="%.17g"), root=out)
    safeio.atomic_write_text(md, markdown_table(df), root=out)
    return csv, md, df


def _coarse(iterates) -> np.ndarray:
    """Which iterates belong to the coarse phase (``coarsening`` > 1; a table without the
    column, e.g. from an archive older than it, has none)."""
    if "coarsening" not in iterates:
        return np.zeros(len(iterates), bool)
    return iterates["coarsening"].to_numpy() > 1


def draw_convergence(cases: list[CaseData], out: Path, name: str = "convergence") -> list[Path]:
    """E_tot [kJ] of every SCA iterate (``/sca/iterate``; iteration 0 = the initial point,
    hover and transmit at the UEs) against the iteration, one panel per SCA technique, one
    line per Q [Mbit], to ``<out>/figures/<name>.{png,pdf}``; the iterates of the coarse
    phase of ``solver.coarse_to_fine`` (solvers/coarse.py: merged segments, not plans of the
    problem at N) are drawn dotted, up to the ``resampled`` iterate that goes back to N.  The last
    iterate (the result) is a filled marker for a case that converged to a feasible result, a hollow
    one (and no iterate markers) for any other.  A technique whose archives hold a single iterate
    (low complexity: no SCA loop) has no panel."""
    plt = pyplot()
    techniques = [
        t
        for t in _ordered(c.technique for c in cases)
        if any(len(c.archive.iterates) > 1 for c in cases if c.technique == t)
    ]
    n = max(len(techniques), 1)
    fig, axes = plt.subplots(
        n,
        1,
        figsize=(COLUMN_IN, 1.25 * n + 0.7),
        sharex=True,
        constrained_layout=True,
        squeeze=False,
    )
    Qs = sorted({c.Q_mbit for c in cases})
    colors = dict(zip(Qs, q_colors(len(Qs)), strict=True))
    for ax, t in zip(axes[:, 0], techniques, strict=False):
        for c in sorted((c for c in cases if c.technique == t), key=lambda c: c.Q_mbit):
            it = c.archive.iterates
            col = colors[c.Q_mbit]
            x, y = it["iteration"].to_numpy(), it["energy_j"].to_numpy() / 1e3
            dots = len(it) <= 20 and c.ok  # small filled dots only on a converged case
            coarse = _coarse(it)
            if coarse.any():  # dotted from the initial point to the resampled iterate
                k = int(np.flatnonzero(coarse)[-1]) + 2
                ax.plot(x[:k], y[:k], ":", lw=0.9, color=col)
                x, y = x[k - 1 :], y[k - 1 :]
            ax.plot(x, y, "-o" if dots else "-", ms=1.8, lw=0.9, color=col)
            ax.plot(
                x[-1:],
                y[-1:],
                "o",
                ms=3.5 if c.ok else 4.5,
                color=col,
                mfc=col if c.ok else "white",
                mew=0.8,
                zorder=3,
            )
        ax.text(
            0.98, 0.92, technique_label(t), transform=ax.transAxes, ha="right", va="top", fontsize=7
        )
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_ylabel("$E_{tot}$ [kJ]")
    axes[-1, 0].set_xlabel("SCA iteration (0: hover at the UEs)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colors[q], lw=0.9, marker="o", ms=1.8) for q in Qs]
    labels = [q_label(q) for q in Qs]
    if any(not c.ok for c in cases if c.technique in techniques):
        handles.append(Line2D([], [], ls="none", marker="o", ms=4.5, mfc="white", mec="0.3"))
        labels.append(HOLLOW_LABEL)
    if any(_coarse(c.archive.iterates).any() for c in cases if c.technique in techniques):
        handles.append(Line2D([], [], ls=":", lw=0.9, color="0.3"))
        labels.append("coarse phase")
    fig.legend(
        handles,
        labels,
        loc="outside upper center",
        ncol=min(len(labels), 3 if len(labels) > len(Qs) else 4),
        fontsize=6,
        frameon=False,
        handlelength=1.4,
        columnspacing=0.8,
    )
    return save_figure(fig, out, name)
