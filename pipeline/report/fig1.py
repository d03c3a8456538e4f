"""Fig. 1: the deployment (q_0, q_F, UEs, IRSs and heights) standing in for the paper's
system-model picture."""

from __future__ import annotations

from pathlib import Path

from pipeline.report.style import COLUMN_IN, draw_deployment, map_axes, pyplot, save_figure


def draw_fig1(scenario: dict, out: Path, name: str = "fig1") -> list[Path]:
    """Draw the deployment map of ``scenario`` (a resolved scenario dict, positions [m],
    heights H_A, H_I, H_U [m], M elements per IRS) to ``<out>/figures/fig1.{png,pdf}``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_IN, COLUMN_IN * 1.05), constrained_layout=True)
    q0, qF = scenario["q_0"], scenario["q_F"]
    ax.plot(
        [q0[0], qF[0]],
        [q0[1], qF[1]],
        ls=":",
        color="0.5",
        lw=0.8,
        label=r"straight line $\mathbf{q}_0 \to \mathbf{q}_F$",
    )
    draw_deployment(ax, scenario, annotate=True)
    map_axes(ax, scenario, margin_m=10.0)
    note = (
        f"UAV altitude $H_A$ = {scenario['H_A']:g} m, IRS height $H_I$ = {scenario['H_I']:g} m,\n"
        f"UE height $H_U$ = {scenario['H_U']:g} m, $M$ = {scenario['M']:g} elements per IRS"
    )
    ax.set_title(note, fontsize=6.5)
    fig.legend(loc="outside lower center", ncol=3, fontsize=6.5, frameon=False)
    return save_figure(fig, out, name)
