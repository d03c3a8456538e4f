"""Fig. 7 (energy against data constraint), the energy table, and the convergence figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .sources import CaseData
from .style import (COLUMN_IN, HEIGHT_IN, TECHNIQUE_COLOR, TECHNIQUE_MARKER, TECHNIQUE_ORDER,
                    TECHNIQUE_STYLE, pyplot, q_colors, q_label, save_figure, technique_label)


def _ordered(techniques) -> list[str]:
    ts = list(dict.fromkeys(techniques))
    return [t for t in TECHNIQUE_ORDER if t in ts] + [t for t in ts if t not in TECHNIQUE_ORDER]


def draw_fig7(cases: list[CaseData], out: Path, name: str = "fig7") -> list[Path]:
    """Fig. 7: total energy E_tot [kJ] against the per-UE data constraint Q [Mbit], one line
    per technique.  An infeasible case (judged on the original problem) is an open marker."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_IN, HEIGHT_IN), constrained_layout=True)
    for t in _ordered(c.technique for c in cases):
        cs = sorted((c for c in cases if c.technique == t), key=lambda c: c.Q_mbit)
        Q = np.array([c.Q_mbit for c in cs])
        E = np.array([c.result.energy_j for c in cs]) / 1e3
        ok = np.array([bool(c.result.feasible) for c in cs])
        col = TECHNIQUE_COLOR.get(t)
        mk = TECHNIQUE_MARKER.get(t, "o")
        ax.plot(Q, E, TECHNIQUE_STYLE.get(t, "-"), color=col, lw=1.0, marker=mk, ms=3.2,
                label=technique_label(t))
        if (~ok).any():
            ax.plot(Q[~ok], E[~ok], mk, ms=6, mfc="none", mec="r", mew=0.8,
                    label=f"{technique_label(t)}: infeasible")
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel("UAV energy consumption [kJ]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=6.5, loc="upper left")
    return save_figure(fig, out, name)


def energy_table(cases: list[CaseData]):
    """Long table, one row per distinct case (by case id): technique, Q [Mbit], E_tot [J],
    feasible, converged, iterations, status, studies sharing it, case id."""
    import pandas as pd

    rows: dict[str, dict] = {}
    for c in cases:
        if c.case_id in rows:
            if c.study not in rows[c.case_id]["studies"].split(","):
                rows[c.case_id]["studies"] += f",{c.study}"
            continue
        r = c.result
        rows[c.case_id] = {"technique": c.technique, "Q_mbit": c.Q_mbit,
                           "energy_j": float(r.energy_j), "feasible": bool(r.feasible),
                           "converged": bool(r.converged), "iterations": int(r.iterations),
                           "status": r.status, "studies": c.study, "case_id": c.case_id}
    df = pd.DataFrame(list(rows.values()), columns=["technique", "Q_mbit", "energy_j", "feasible",
                                                    "converged", "iterations", "status",
                                                    "studies", "case_id"])
    order = {t: i for i, t in enumerate(TECHNIQUE_ORDER)}
    if len(df):
        df = df.assign(_o=df["technique"].map(lambda t: order.get(t, 99)))
        df = df.sort_values(["_o", "technique", "Q_mbit"]).drop(columns="_o").reset_index(drop=True)
    return df


def markdown_table(df) -> str:
    """Markdown pivot of :func:`energy_table`: rows Q [Mbit], columns technique, cells
    ``E_tot [J] (iterations)``; an infeasible case is marked ``infeasible``."""
    if not len(df):
        return "(no archived cases)\n"
    techniques = _ordered(df["technique"])
    head = "| Q [Mbit] | " + " | ".join(f"{technique_label(t)}: E_tot [J] (iterations)"
                                        for t in techniques) + " |"
    lines = [head, "|---:|" + "---:|" * len(techniques)]
    for Q in sorted(df["Q_mbit"].unique()):
        cells = []
        for t in techniques:
            r = df[(df["technique"] == t) & (df["Q_mbit"] == Q)]
            if not len(r):
                cells.append("-")
                continue
            r = r.iloc[0]
            cell = f"{r['energy_j']:.2f} ({r['iterations']})"
            if not r["feasible"]:
                cell += " infeasible"
            cells.append(cell)
        lines.append(f"| {Q:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_energy_table(cases: list[CaseData], out: Path) -> tuple[Path, Path, object]:
    """``<out>/energy_table.csv`` (long, full precision) and ``<out>/energy_table.md``."""
    df = energy_table(cases)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "energy_table.csv"
    md = out / "energy_table.md"
    tmp = csv.with_name(".energy_table.partial.csv")
    df.to_csv(tmp, index=False, float_format="%.17g")
    tmp.replace(csv)
    md.write_text(markdown_table(df), encoding="utf-8")
    return csv, md, df


def draw_convergence(cases: list[CaseData], out: Path, name: str = "convergence") -> list[Path]:
    """E_tot [kJ] of every SCA iterate (``/sca/iterate``; iteration 0 = the initial point,
    hover and transmit at the UEs) against the iteration, one panel per SCA technique, one
    line per Q [Mbit], to ``<out>/figures/<name>.{png,pdf}``.  A technique whose archives hold
    a single iterate (low complexity: no SCA loop) has no panel."""
    plt = pyplot()
    techniques = [t for t in _ordered(c.technique for c in cases)
                  if any(len(c.archive.iterates) > 1 for c in cases if c.technique == t)]
    n = max(len(techniques), 1)
    fig, axes = plt.subplots(n, 1, figsize=(COLUMN_IN, 1.25 * n + 0.7), sharex=True,
                             constrained_layout=True, squeeze=False)
    Qs = sorted({c.Q_mbit for c in cases})
    colors = dict(zip(Qs, q_colors(len(Qs))))
    for ax, t in zip(axes[:, 0], techniques):
        for c in sorted((c for c in cases if c.technique == t), key=lambda c: c.Q_mbit):
            it = c.archive.iterates
            ax.plot(it["iteration"], it["energy_j"] / 1e3, "-o" if len(it) <= 20 else "-",
                    ms=1.8, lw=0.9, color=colors[c.Q_mbit], label=q_label(c.Q_mbit))
        ax.text(0.98, 0.92, technique_label(t), transform=ax.transAxes, ha="right", va="top",
                fontsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_ylabel("$E_{tot}$ [kJ]")
    axes[-1, 0].set_xlabel("SCA iteration (0: hover at the UEs)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 4),
               fontsize=6, frameon=False, handlelength=1.4, columnspacing=0.8)
    return save_figure(fig, out, name)
