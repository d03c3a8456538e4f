"""Figs. 4 and 5: speed V_n = Delta_n / T_n and flight time T_n against the segment n.

A case that did not converge to a feasible result has hollow markers along its line and its
outcome in the legend (report.md lists it under the figure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.model.power import speeds
from pipeline.report.sources import CaseData
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    hollow,
    legend_above,
    outcome_label,
    pyplot,
    q_colors,
    q_label,
    save_figure,
)


def _draw(cases: list[CaseData], out: Path, name: str, ylabel: str, values, v_e=None, v_me=None):
    plt = pyplot()
    cases = sorted(cases, key=lambda c: c.Q_mbit)
    fig, ax = plt.subplots(figsize=(COLUMN_IN, HEIGHT_IN), constrained_layout=True)
    for c, col in zip(cases, q_colors(len(cases)), strict=True):
        y = values(c)
        n = np.arange(1, len(y) + 1)
        ax.plot(
            n,
            y,
            "-",
            color=col,
            lw=0.9,
            label=outcome_label(q_label(c.Q_mbit), c),
            **({} if c.ok else hollow(col, len(y))),
        )
    for v, tag in ((v_e, "V_e"), (v_me, "V_{me}")):
        if v is None:
            continue
        ax.axhline(v, color="0.4", ls=(0, (1, 2)), lw=0.8, zorder=0)
        ax.annotate(
            f"${tag}$ = {v:.1f} m/s",
            (0.01, v),
            xycoords=("axes fraction", "data"),
            xytext=(0, 3),
            textcoords="offset points",
            ha="left",
            fontsize=6.5,
        )
    ax.set_xlabel("Path segment $n$")
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlim(left=0)
    top = max(
        [float(np.nanmax(values(c))) for c in cases if np.isfinite(values(c)).any()]
        + ([v_e] if v_e is not None else [])
        + [0.0]
    )
    ax.set_ylim(0, 1.12 * top if top > 0 else 1.0)
    legend_above(fig, ax)
    return save_figure(fig, out, name)


def draw_fig4(
    cases: list[CaseData],
    out: Path,
    v_e: float | None = None,
    name: str = "fig4",
    v_me: float | None = None,
) -> list[Path]:
    """Fig. 4: UAV speed V_n [m/s] against segment n for the IRS matching cases, one line per
    Q [Mbit]; ``v_e`` (maximum-range) and ``v_me`` (maximum-endurance, minimum-power) speeds
    [m/s] are drawn as dotted lines, by default those the first case's archive recorded."""
    if cases and v_e is None:
        v_e, v_me = cases[0].V_e, cases[0].V_me
    return _draw(
        cases,
        out,
        name,
        "UAV speed $V_n$ [m/s]",
        lambda c: speeds(c.result.q_m, c.result.T_s, idle=np.nan),
        v_e,
        v_me,
    )


def draw_fig5(cases: list[CaseData], out: Path, name: str = "fig5") -> list[Path]:
    """Fig. 5: flight time T_n [s] of segment n for the IRS matching cases, one line per Q."""
    return _draw(
        cases, out, name, "Flight time $T_n$ [s]", lambda c: np.asarray(c.result.T_s, float)
    )
