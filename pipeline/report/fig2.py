"""Fig. 2: closed-form rate R-hat vs Monte Carlo for the SISU case, from a stored curve."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.report.style import COLUMN_IN


def draw_fig2(curve: dict, scenario_dict: dict, out_dir: Path, name: str = "fig2") -> list[Path]:
    """Draw Fig. 2 to ``out_dir/figures/<name>.png`` and ``.pdf``; returns the paths.

    ``curve``: the ``/rate/curve`` fields (see :mod:`pipeline.solvers.ratecurve`), rates [Mbit/s]
    against UAV position x [m]; ``scenario_dict``: the resolved scenario, whose UE and IRS x
    positions are marked.  Top: closed form as lines, Monte Carlo as markers with +-1
    standard-error bars.  Bottom: the relative gap closed form - Monte Carlo [%].
    The Monte Carlo run with geometric LoS probabilities, if present, is data only: on the
    same axes it would hide the comparison the paper's figure makes.
    """
    import numpy as np

    from pipeline.report.style import pyplot

    plt = pyplot()

    x = np.asarray(curve["uav_x_m"])
    cf = np.asarray(curve["closed_form_mbps"])
    cfe = np.asarray(curve["closed_form_exact_moment_mbps"])
    mc = np.asarray(curve["monte_carlo_mbps"])
    se = np.asarray(curve["monte_carlo_stderr_mbps"])
    plt.rcParams.update(
        {
            "font.size": 8,
            "axes.labelsize": 8,
            "legend.fontsize": 6.5,
            "xtick.labelsize": 7,
            "ytick.labelsize": 7,
        }
    )
    fig, (ax, axg) = plt.subplots(
        2,
        1,
        figsize=(COLUMN_IN, 3.6),
        sharex=True,
        gridspec_kw={"height_ratios": [2.2, 1]},
        constrained_layout=True,
    )
    ax.plot(x, cf, "-", color="C0", lw=1.2, label=r"closed form, paper $E[C^2]$")
    ax.plot(x, cfe, "--", color="C1", lw=1.0, label=r"closed form, exact $E[C^2]$")
    ax.errorbar(
        x,
        mc,
        yerr=se,
        fmt="o",
        ms=2.5,
        mfc="none",
        color="k",
        elinewidth=0.6,
        capsize=1.2,
        lw=0,
        label=r"Monte Carlo ($\pm$1 s.e.)",
    )
    ymin, ymax = ax.get_ylim()
    for i, (ux, _uy) in enumerate(scenario_dict.get("q_U", [])):
        for a in (ax, axg):
            a.axvline(ux, color="k", lw=0.5, ls=":")
        ax.plot(
            [ux],
            [ymin],
            "o",
            color="k",
            ms=5,
            clip_on=False,
            zorder=5,
            label="UE" if i == 0 else None,
        )
    for i, (ix, _iy) in enumerate(scenario_dict.get("q_I", [])):
        ax.plot(
            [ix],
            [ymin],
            "D",
            color="k",
            ms=4,
            mfc="w",
            clip_on=False,
            zorder=6,
            label="IRS" if i == 0 else None,
        )
    ax.set_ylim(ymin, ymax)
    ax.set_ylabel("Achievable rate [Mbit/s]")
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.legend(
        loc="outside upper center", ncol=3, frameon=False, handlelength=1.5, columnspacing=0.8
    )

    axg.axhline(0.0, color="0.5", lw=0.5)
    axg.errorbar(
        x,
        100 * (cf - mc) / mc,
        yerr=100 * se / mc,
        fmt="o",
        ms=2,
        mfc="none",
        color="C0",
        elinewidth=0.5,
        capsize=1,
        lw=0,
        label="paper $E[C^2]$",
    )
    axg.plot(x, 100 * (cfe - mc) / mc, "-", color="C1", lw=0.6, label="exact $E[C^2]$")
    axg.set_ylabel("closed form\n$-$ MC [%]")
    axg.set_xlabel("UAV position x [m]")
    axg.set_xlim(x.min(), x.max())
    axg.grid(True, lw=0.3, alpha=0.5)
    lo, hi = axg.get_ylim()
    axg.set_ylim(lo, hi + 0.6 * (hi - lo))  # room for the legend above the points
    axg.legend(loc="upper center", frameon=False, ncol=2, handlelength=1.6)

    from pipeline.report.style import save_figure

    return save_figure(fig, out_dir, name)


def curve_summary(curve: dict) -> dict:
    """Largest relative gaps [-]: closed form vs Monte Carlo, and between the E[C^2] options."""
    cf = np.asarray(curve["closed_form_mbps"])
    cfe = np.asarray(curve["closed_form_exact_moment_mbps"])
    mc = np.asarray(curve["monte_carlo_mbps"])
    se = np.asarray(curve["monte_carlo_stderr_mbps"])
    gap = (cf - mc) / mc
    i = int(np.argmax(np.abs(gap)))
    return {
        "max_rel_gap_closed_vs_mc": float(np.abs(gap[i])),
        "at_x_m": float(curve["uav_x_m"][i]),
        "max_gap_in_stderr": float(np.max(np.abs(cf - mc) / se)),
        "max_rel_gap_exact_vs_paper_moment": float(np.max(np.abs(cfe - cf) / cf)),
        "max_abs_gap_exact_vs_paper_moment_mbps": float(np.max(np.abs(cfe - cf))),
    }


def draw(rc, out_dir: Path, name: str = "fig2") -> list[Path]:
    """Fig. 2 from its archive's data ``rc`` (:class:`pipeline.report.sources.RateCurveData`:
    the curve and the scenario): :func:`draw_fig2`."""
    return draw_fig2(rc.curve, rc.scenario, out_dir, name=name)
