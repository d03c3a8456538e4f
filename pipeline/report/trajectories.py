"""Figs. 3 and 6: UAV trajectories over the deployment (UEs circles, IRSs diamonds)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .sources import CaseData
from .style import (COLUMN_IN, TECHNIQUE_COLOR, TECHNIQUE_ORDER, TECHNIQUE_STYLE,
                    draw_deployment, hollow, legend_above, legend_columns, map_axes,
                    outcome_label, pyplot, q_colors, q_label, save_figure, technique_label)


def draw_fig3(cases: list[CaseData], out: Path, name: str = "fig3") -> list[Path]:
    """Fig. 3: trajectory q [m] of the IRS matching cases, one line per data constraint Q
    [Mbit] (small Q light, large Q dark), to ``<out>/figures/fig3.{png,pdf}``.  A case that
    did not converge to a feasible result has hollow markers along its line and its outcome
    in the legend."""
    plt = pyplot()
    cases = sorted(cases, key=lambda c: c.Q_mbit)
    fig, ax = plt.subplots(figsize=(COLUMN_IN, COLUMN_IN * 1.08), constrained_layout=True)
    for c, col in zip(cases, q_colors(len(cases))):
        q = np.asarray(c.result.q_m)
        ax.plot(q[:, 0], q[:, 1], "-", color=col, lw=1.0, label=outcome_label(q_label(c.Q_mbit), c),
                **({} if c.ok else hollow(col, len(q))))
    if cases:
        draw_deployment(ax, cases[0].scenario)
        map_axes(ax, cases[0].scenario)
    legend_above(fig, ax, ncol=4)
    return save_figure(fig, out, name)


def draw_fig6(cases: list[CaseData], out: Path, name: str = "fig6") -> list[Path]:
    """Fig. 6: trajectories q [m] of every technique at the lowest and the highest data
    constraint Q [Mbit] of ``cases`` (two panels side by side, one legend above), to
    ``<out>/figures/<name>.{png,pdf}``.  A case that did not converge to a feasible result
    has hollow markers along its line and its outcome in the legend."""
    plt = pyplot()
    Qs = sorted({c.Q_mbit for c in cases})
    panels = [Qs[0], Qs[-1]] if len(Qs) > 1 else Qs
    fig, axes = plt.subplots(1, len(panels), figsize=(COLUMN_IN, COLUMN_IN * 0.64),
                             constrained_layout=True, squeeze=False, sharey=True)
    for ax, Q, tag in zip(axes[0], panels, "ab"):
        here = [c for c in cases if c.Q_mbit == Q]
        order = [t for t in TECHNIQUE_ORDER if any(c.technique == t for c in here)]
        for t in order + sorted({c.technique for c in here} - set(order)):
            c = next(c for c in here if c.technique == t)
            q = np.asarray(c.result.q_m)
            col = TECHNIQUE_COLOR.get(t)
            ax.plot(q[:, 0], q[:, 1], TECHNIQUE_STYLE.get(t, "-"), color=col, lw=1.0,
                    label=outcome_label(technique_label(t), c),
                    **({} if c.ok else hollow(col, len(q))))
        draw_deployment(ax, here[0].scenario, ms=4.0)
        map_axes(ax, here[0].scenario)
        level = "" if len(panels) == 1 else ("low, " if Q == panels[0] else "high, ")
        ax.set_title(f"({tag}) {level}{q_label(Q)}", fontsize=7)
        if ax is not axes[0][0]:
            ax.set_ylabel("")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=legend_columns(labels, 3),
               fontsize=6, frameon=False, handlelength=2.2, columnspacing=1.0)
    return save_figure(fig, out, name)
