"""Figs. 3 and 6: UAV trajectories over the deployment (UEs circles, IRSs diamonds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.report.sources import CaseData
from pipeline.report.style import (
    COLUMN_IN,
    TECHNIQUE_COLOR,
    TECHNIQUE_ORDER,
    TECHNIQUE_STYLE,
    draw_deployment,
    hollow,
    legend_above,
    map_axes,
    outcome_label,
    pyplot,
    q_colors,
    q_label,
    save_figure,
    technique_label,
)
from pipeline.study.cases import axes_label

#: a panel title of a sweep point longer than this names the point by its number [chars]
TITLE_MAX = 48


def point_titles(points: list[tuple]) -> list[str]:
    """A panel title per point of a study's ``[sweep]`` axes other than Q: ``key = value``,
    or, where that is longer than :data:`TITLE_MAX` (a list of positions), ``key: value i of
    n`` (the values are in the report's case tables)."""
    titles = []
    for i, axes in enumerate(points):
        t = axes_label(axes)
        if len(t) > TITLE_MAX:
            t = f"{', '.join(k for k, _ in axes)}: value {i + 1} of {len(points)}"
        titles.append(t)
    return titles


def draw_fig3(cases: list[CaseData], out: Path, name: str = "fig3") -> list[Path]:
    """Fig. 3: trajectory q [m] of the IRS matching cases, one line per data constraint Q
    [Mbit] (small Q light, large Q dark), to ``<out>/figures/fig3.{png,pdf}``.  A case that
    did not converge to a feasible result has hollow markers along its line and its outcome
    in the legend.  A study that sweeps other keys (``[sweep]`` axes besides Q) gets one
    panel per point, each with its own deployment (UEs, IRSs) and titled by the point."""
    plt = pyplot()
    cases = sorted(cases, key=lambda c: c.Q_mbit)
    points = list(dict.fromkeys(c.axes for c in cases)) or [()]
    Qs = sorted({c.Q_mbit for c in cases})
    color = dict(zip(Qs, q_colors(len(Qs)), strict=True))
    ncol = min(len(points), 3)
    nrow = -(-len(points) // ncol)
    size = (
        (COLUMN_IN, COLUMN_IN * 1.08)
        if ncol == 1
        else (COLUMN_IN * 0.8 * ncol, COLUMN_IN * 0.8 * nrow + 0.4)
    )
    fig, axes = plt.subplots(nrow, ncol, figsize=size, constrained_layout=True, squeeze=False)
    for ax in axes.flat[len(points) :]:
        ax.set_visible(False)
    for ax, point, title in zip(axes.flat, points, point_titles(points), strict=False):
        here = [c for c in cases if c.axes == point]
        for c in here:
            q = np.asarray(c.result.q_m)
            col = color[c.Q_mbit]
            ax.plot(
                q[:, 0],
                q[:, 1],
                "-",
                color=col,
                lw=1.0,
                label=outcome_label(q_label(c.Q_mbit), c),
                **({} if c.ok else hollow(col, len(q))),
            )
        if here:
            draw_deployment(ax, here[0].scenario, ms=5.0 if len(points) == 1 else 4.0)
            map_axes(ax, here[0].scenario)
        if len(points) > 1:
            ax.set_title(title, fontsize=6)
    # one legend above for every panel: each Q once, and each case's outcome if not converged
    legend_above(fig, list(axes.flat[: len(points)]), ncol=4)
    return save_figure(fig, out, name)


def draw_fig6(cases: list[CaseData], out: Path, name: str = "fig6") -> list[Path]:
    """Fig. 6: trajectories q [m] of every technique at the lowest and the highest data
    constraint Q [Mbit] of ``cases`` (two panels side by side, one legend above), to
    ``<out>/figures/<name>.{png,pdf}``.  A case that did not converge to a feasible result
    has hollow markers along its line and its outcome in the legend.  A study that sweeps
    other keys gets one row of panels per point, titled by the point."""
    plt = pyplot()
    Qs = sorted({c.Q_mbit for c in cases})
    panels = [Qs[0], Qs[-1]] if len(Qs) > 1 else Qs
    points = list(dict.fromkeys(c.axes for c in cases)) or [()]
    titles = point_titles(points)
    fig, axes = plt.subplots(
        len(points),
        len(panels),
        figsize=(COLUMN_IN, COLUMN_IN * 0.64 * len(points)),
        constrained_layout=True,
        squeeze=False,
        sharey=True,
    )
    for row, point, ptitle in zip(axes, points, titles, strict=True):
        for ax, Q, tag in zip(row, panels, "ab", strict=False):
            here = [c for c in cases if c.Q_mbit == Q and c.axes == point]
            if not here:
                ax.set_visible(False)
                continue
            order = [t for t in TECHNIQUE_ORDER if any(c.technique == t for c in here)]
            for t in order + sorted({c.technique for c in here} - set(order)):
                c = next(c for c in here if c.technique == t)
                q = np.asarray(c.result.q_m)
                col = TECHNIQUE_COLOR.get(t)
                ax.plot(
                    q[:, 0],
                    q[:, 1],
                    TECHNIQUE_STYLE.get(t, "-"),
                    color=col,
                    lw=1.0,
                    label=outcome_label(technique_label(t), c),
                    **({} if c.ok else hollow(col, len(q))),
                )
            draw_deployment(ax, here[0].scenario, ms=4.0)
            map_axes(ax, here[0].scenario)
            level = "" if len(panels) == 1 else ("low, " if Q == panels[0] else "high, ")
            where = f"\n{ptitle}" if len(points) > 1 else ""
            ax.set_title(f"({tag}) {level}{q_label(Q)}{where}", fontsize=7 if not where else 6)
            if ax is not row[0]:
                ax.set_ylabel("")
    legend_above(fig, list(axes.flat), ncol=3, handlelength=2.2)
    return save_figure(fig, out, name)
