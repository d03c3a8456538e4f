"""Paper-like figure style shared by every figure: IEEE column width, fonts, markers, saving.

UEs are black circles and IRSs black diamonds (paper Sec. V); q_0 and q_F are marked with a
triangle and a square.  Figures are saved as PNG (300 dpi) and PDF (Type 42 fonts) under
``<out>/figures/`` through an exclusively created temporary (:mod:`pipeline.store.safeio`), so a
half-written file never has a final name.
PDF fonts are Type 3 (matplotlib's default): Type 42 embedding re-parses the TrueType font
for every file and tripled the report's drawing time (measured: 0.94 vs 0.39 s a figure).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.store import safeio
from pipeline.study.techniques import NAMES, REGISTRY

COLUMN_IN = 3.5  # IEEE single column width [in]
HEIGHT_IN = 2.6  # default figure height [in]

#: legend label, colour, line style and marker of each technique, from the one registry
#: (pipeline/study/techniques.py), so every figure agrees
TECHNIQUE_LABEL = {n: t.label for n, t in REGISTRY.items()}
TECHNIQUE_COLOR = {n: t.color for n, t in REGISTRY.items()}
TECHNIQUE_STYLE = {n: t.linestyle for n, t in REGISTRY.items()}
TECHNIQUE_MARKER = {n: t.marker for n, t in REGISTRY.items()}
TECHNIQUE_ORDER = NAMES


#: matplotlib's configuration and font cache go here under ``--out`` (a hidden folder, never a
#: study's) unless MPLCONFIGDIR says otherwise: nothing is written outside ``--out``
MPL_CACHE = ".cache/matplotlib"
#: set by the command line (pipeline/cli.py), whose process draws into one ``--out``; a
#: notebook or script keeps matplotlib's own cache folder (it may draw into several)
CACHE_UNDER_OUT = False


def keep_cache_under(out) -> None:
    """Point MPLCONFIGDIR at ``<out>/.cache/matplotlib`` (:data:`MPL_CACHE`) unless it is set
    or matplotlib is already imported: its font cache (built once, ~1 s) would otherwise be
    written to ~/.cache.  Called by the report entry points before the first figure; only
    in a command-line process (:data:`CACHE_UNDER_OUT`)."""
    import os
    import sys

    if not CACHE_UNDER_OUT or "MPLCONFIGDIR" in os.environ or "matplotlib" in sys.modules:
        return
    from pathlib import Path

    from pipeline.store import safeio

    d = Path(out) / MPL_CACHE
    try:
        safeio.ensure_dir(d, out)
    except OSError:
        return  # matplotlib falls back to a temporary folder of its own, with a warning
    os.environ["MPLCONFIGDIR"] = str(d)


def pyplot():
    """matplotlib.pyplot on the Agg backend with the paper style applied."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "font.size": 8,
            "axes.labelsize": 8,
            "axes.titlesize": 8,
            "legend.fontsize": 6.5,
            "xtick.labelsize": 7,
            "ytick.labelsize": 7,
            "lines.linewidth": 1.0,
            "axes.linewidth": 0.6,
            "pdf.fonttype": 3,
            "savefig.dpi": 300,
            "legend.framealpha": 0.85,
        }
    )
    return plt


#: legend text of the hollow markers: cases whose result did not converge or is infeasible
#: (each is listed under its figure in report.md)
HOLLOW_LABEL = "hollow: did not converge"  # not converged, solver stopped or infeasible


def hollow(color, n_points: int = 1, ms: float = 4.0) -> dict:
    """Line keywords of a case that did not converge to a feasible result: hollow markers
    (white inside, so the line through them does not fill them) in ``color`` along the line
    (about ten of ``n_points``).  Converged, feasible cases are drawn without them (and
    filled where a figure marks points)."""
    return dict(
        marker="o", ms=ms, mfc="white", mec=color, mew=0.8, markevery=max(int(n_points) // 10, 1)
    )


def outcome_label(label: str, case) -> str:
    """``label``, with the outcome appended for a case that is not converged and feasible."""
    return label if case.ok else f"{label} ({case.verdict.text})"


def technique_label(t: str) -> str:
    return TECHNIQUE_LABEL.get(t, t)


def q_label(q_mbit: float) -> str:
    """Legend text of a per-UE data constraint Q [Mbit]."""
    return f"$Q$ = {q_mbit:g} Mbit"


def q_colors(n: int):
    """``n`` colours from light to dark (small to large Q), readable in grey print."""
    plt = pyplot()
    cmap = plt.get_cmap("viridis")
    return [cmap(0.9 * i / max(n - 1, 1)) for i in range(n)]


def _away(p, others, dist_pt: float = 6.0):
    """Text offset [points] and alignment that put a label on the side of ``p`` facing away
    from the nearest of ``others`` (so labels of close markers do not overlap)."""
    import numpy as np

    p = np.asarray(p, float)
    o = np.asarray([x for x in others if not np.allclose(x, p)], float).reshape(-1, 2)
    if len(o) == 0:
        d = np.array([1.0, 1.0])
    else:
        d = p - o[np.argmin(np.linalg.norm(o - p, axis=1))]
    d = d / max(np.linalg.norm(d), 1e-12)
    ha = "left" if d[0] > 0.3 else ("right" if d[0] < -0.3 else "center")
    va = "bottom" if d[1] > 0.3 else ("top" if d[1] < -0.3 else "center")
    return (dist_pt * d[0], dist_pt * d[1]), ha, va


def draw_deployment(
    ax, scenario: dict, legend: bool = True, annotate: bool = False, ms: float = 5.0
) -> None:
    """UEs (black circles), IRSs (black diamonds), q_0 and q_F on ``ax`` [m, m].

    ``scenario`` is a resolved scenario dict (``q_U``, ``q_I``, ``q_0``, ``q_F`` [m]).
    ``annotate`` writes UE/IRS numbers beside the markers, away from the nearest neighbour.
    """
    q_U = [tuple(p) for p in scenario.get("q_U", [])]
    q_I = [tuple(p) for p in scenario.get("q_I", [])]
    every = q_U + q_I
    for i, (x, y) in enumerate(q_I):
        ax.plot(
            x,
            y,
            "D",
            color="k",
            ms=ms * 0.9,
            mfc="k",
            zorder=6,
            label="IRS" if (i == 0 and legend) else None,
        )
    for i, (x, y) in enumerate(q_U):
        ax.plot(
            x,
            y,
            "o",
            color="k",
            ms=ms,
            mfc="k",
            zorder=6,
            label="UE" if (i == 0 and legend) else None,
        )
    if annotate:
        for name, pts in (("UE", q_U), ("IRS", q_I)):
            for i, p in enumerate(pts):
                off, ha, va = _away(p, every)
                ax.annotate(
                    f"{name} {i + 1}",
                    p,
                    xytext=off,
                    textcoords="offset points",
                    fontsize=6,
                    ha=ha,
                    va=va,
                )
    for key, marker, name in (("q_0", "^", r"$\mathbf{q}_0$"), ("q_F", "s", r"$\mathbf{q}_F$")):
        if key in scenario:
            x, y = scenario[key]
            ax.plot(x, y, marker, color="k", mfc="w", ms=ms, zorder=7)
            ax.annotate(name, (x, y), xytext=(4, 3), textcoords="offset points", fontsize=7)


def map_axes(ax, scenario: dict, margin_m: float = 8.0) -> None:
    """Equal-aspect x/y axes in metres covering q_0, q_F, UEs and IRSs plus ``margin_m``."""
    pts = [scenario.get("q_0", (0, 0)), scenario.get("q_F", (0, 0))]
    pts += list(scenario.get("q_U", [])) + list(scenario.get("q_I", []))
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    ax.set_xlim(min(xs) - margin_m, max(xs) + margin_m)
    ax.set_ylim(min(ys) - margin_m, max(ys) + margin_m)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)


def legend_columns(labels, ncol: int, width_chars: int = 80) -> int:
    """At most ``ncol`` legend columns, fewer when the labels are long (e.g. with an outcome
    appended), so that a row of a 6 pt legend fits a column-wide figure (~``width_chars``
    characters, handle and spacing counted as 6 per entry)."""
    longest = max((len(str(x)) for x in labels), default=1)
    return max(1, min(int(ncol), width_chars // (longest + 6)))


def legend_above(fig, ax, ncol: int = 3, handlelength: float = 1.8) -> None:
    """One legend above the axes, outside the data (constrained layout), for the lines of
    ``ax`` or of several axes (each label once: the panels of one figure share it)."""
    by_label: dict = {}
    for a in ax if isinstance(ax, (list, tuple)) else [ax]:
        for h, lab in zip(*a.get_legend_handles_labels(), strict=True):
            by_label.setdefault(lab, h)
    labels = list(by_label)
    fig.legend(
        list(by_label.values()),
        labels,
        loc="outside upper center",
        ncol=legend_columns(labels, ncol),
        fontsize=6,
        frameon=False,
        handlelength=handlelength,
        columnspacing=1.0,
    )


def save_figure(fig, out: Path, name: str) -> list[Path]:
    """Save ``fig`` as ``<out>/figures/<name>.png`` and ``.pdf``; close it; return the paths.
    Each file is written atomically, never through a link (:mod:`pipeline.store.safeio`)."""
    plt = pyplot()
    fig_dir = safeio.ensure_dir(Path(out) / "figures", out)
    paths = []
    try:
        for ext in ("png", "pdf"):
            paths.append(safeio.save_figure_atomic(fig, fig_dir / f"{name}.{ext}", out, dpi=300))
    finally:
        plt.close(fig)
    return paths
