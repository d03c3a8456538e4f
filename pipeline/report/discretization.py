"""How the result depends on the path discretization N (solvers/refine.py), from archives.

* :func:`draw_discretization`: E_tot against the path budget N Delta_max [m] of the
  ``discretization`` study (the paper's discretization at five N_headroom values), one line
  per technique and Q, the ``converged`` result of the same technique and Q (study
  ``fig7_converged``) marked on it.
* :func:`draw_fig7_converged`: Fig. 7 under both discretizations, one figure, two line styles.
* :func:`measured_table`: paper against converged at each Q of both (E_tot, N, path length,
  refinements, wall time), for report.md and the README.

Which discretization a case used is read from its archived solver options
(:meth:`pipeline.report.sources.CaseData.value`), never from the study it was found in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.model.power import segment_lengths
from pipeline.report.deployment_savings import ORDER_RTOL
from pipeline.report.energy import _ordered
from pipeline.report.markdown import cell, relative
from pipeline.report.sources import CaseData
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    TECHNIQUE_COLOR,
    TECHNIQUE_MARKER,
    pyplot,
    save_figure,
    technique_label,
)
from pipeline.study.figures import DISCRETIZATION_FIGURES
from pipeline.study.figures import REGISTRY as FIGURES

PAPER, CONVERGED = "paper", "converged"
COMPANION = FIGURES["discretization"].companion


def setting(c: CaseData) -> str:
    """The case's ``solver.discretization``: ``paper`` or ``converged``."""
    return str(c.value("solver.discretization"))


def budget_m(c: CaseData) -> float:
    """The path budget N Delta_max of the case's result [m]."""
    return float(np.asarray(c.result.T_s).size * float(c.scenario["Delta_max"]))


def path_m(c: CaseData) -> float:
    """The length of the result's path [m]."""
    return float(segment_lengths(c.result.q_m).sum())


def draw_discretization(
    cases: list[CaseData], out: Path, name: str = "discretization"
) -> list[Path]:
    """E_tot [kJ] against N Delta_max [m], one panel per Q [Mbit], one line per technique
    through its paper-discretization cases (filled: converged and feasible, hollow: any
    other outcome), and a star at the technique's ``converged`` result (its final N)."""
    plt = pyplot()
    Qs = sorted({c.Q_mbit for c in cases if setting(c) == PAPER})
    fig, axes = plt.subplots(
        1,
        max(len(Qs), 1),
        figsize=(2 * COLUMN_IN, HEIGHT_IN),
        constrained_layout=True,
        squeeze=False,
    )
    for ax, Q in zip(axes[0], Qs, strict=False):
        here = [c for c in cases if c.Q_mbit == Q]
        for t in _ordered(c.technique for c in here):
            col = TECHNIQUE_COLOR.get(t)
            mk = TECHNIQUE_MARKER.get(t, "o")
            cs = sorted((c for c in here if c.technique == t and setting(c) == PAPER), key=budget_m)
            x = np.array([budget_m(c) for c in cs])
            y = np.array([c.result.energy_j for c in cs]) / 1e3
            ok = np.array([c.ok for c in cs], dtype=bool)
            if len(cs):
                ax.plot(x, y, "-", color=col, lw=0.9)
                ax.plot(
                    x[ok],
                    y[ok],
                    mk,
                    ls="none",
                    color=col,
                    ms=3.2,
                    label=f"{technique_label(t)}, paper N",
                )
                ax.plot(x[~ok], y[~ok], mk, ls="none", ms=4.5, mfc="none", mec=col)
            for c in (c for c in here if c.technique == t and setting(c) == CONVERGED):
                ax.plot(
                    [budget_m(c)],
                    [c.result.energy_j / 1e3],
                    "*",
                    ms=8,
                    mfc=col if c.ok else "white",
                    mec="black",
                    mew=0.6,
                    label=f"{technique_label(t)}, converged",
                )
        ax.set_title(f"$Q$ = {Q:g} Mbit", fontsize=8)
        ax.set_xlabel(r"path budget $N\Delta_{max}$ [m]")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0, 0].set_ylabel("UAV energy consumption [kJ]")
    if Qs:
        axes[0, -1].legend(fontsize=6, loc="upper right")
    return save_figure(fig, out, name)


def energy_series(ax, cases, technique: str, s: str, ls: str, lw: float, ms: float, label):
    """One line of E_tot [kJ] against Q [Mbit]: ``technique``'s cases of discretization
    setting ``s``, filled markers where converged, hollow elsewhere (nothing if none)."""
    cs = sorted(
        (c for c in cases if c.technique == technique and setting(c) == s),
        key=lambda c: c.Q_mbit,
    )
    if not cs:
        return
    col, mk = TECHNIQUE_COLOR.get(technique), TECHNIQUE_MARKER.get(technique, "o")
    Q = np.array([c.Q_mbit for c in cs])
    E = np.array([c.result.energy_j for c in cs]) / 1e3
    ok = np.array([c.ok for c in cs], dtype=bool)
    ax.plot(Q, E, ls, color=col, lw=lw, label=label)
    ax.plot(Q[ok], E[ok], mk, ls="none", color=col, ms=ms)
    ax.plot(Q[~ok], E[~ok], mk, ls="none", ms=4.5, mfc="none", mec=col)


def draw_fig7_converged(
    cases: list[CaseData], out: Path, name: str = "fig7_converged"
) -> list[Path]:
    """Fig. 7 (E_tot [kJ] against Q [Mbit]) under both discretizations: the paper's dashed
    and thin, the converged one solid; one colour per technique.  Cases that did not end
    ``converged`` are hollow markers."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_IN, 1.35 * HEIGHT_IN), constrained_layout=True)
    for t in _ordered(c.technique for c in cases):
        for s, ls, lw in ((PAPER, "--", 0.8), (CONVERGED, "-", 1.2)):
            label = f"{technique_label(t)} ({s} N)"
            energy_series(ax, cases, t, s, ls, lw, 2.8 if s == PAPER else 3.4, label)
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel("UAV energy consumption [kJ]")
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.legend(loc="outside lower center", ncol=2, fontsize=5.5, frameon=False)
    return save_figure(fig, out, name)


def measured_table(cases: list[CaseData], Qs=None) -> str:
    """Markdown: per technique and Q (``Qs``, default all with both settings) E_tot [J],
    final N, path length [m] and wall time [s] under the paper's and the converged
    discretization, the refinements and the change of E_tot; "-" where one is not archived."""
    by = {(c.technique, c.Q_mbit, setting(c)): c for c in cases}
    keys = {(t, q) for t, q, _ in by}
    techniques = _ordered(t for t, _ in keys)
    if Qs is not None:
        keys = {k for k in keys if k[1] in set(Qs)}
    lines = [
        "| technique | Q [Mbit] | paper: E_tot [J] | N | path [m] | wall [s] "
        "| converged: E_tot [J] | N | path [m] | refinements | wall [s] | change | outcome |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for t in techniques:
        for _, Q in sorted(k for k in keys if k[0] == t):
            p, c = by.get((t, Q, PAPER)), by.get((t, Q, CONVERGED))
            if p is None and c is None:
                continue

            def cols(x, refinements=False):
                if x is None:
                    return ["-"] * (5 if refinements else 4)
                r = x.result
                got = [f"{r.energy_j:.1f}", f"{np.asarray(r.T_s).size}", f"{path_m(x):.1f}"]
                if refinements:
                    got.append(f"{r.refinements}")
                return got + [f"{r.wall_time_s:.0f}"]

            change = (
                f"{100 * (c.result.energy_j - p.result.energy_j) / p.result.energy_j:+.1f} %"
                if p is not None and c is not None
                else "-"
            )
            outcome = c.verdict.detail() if c is not None else "-"
            lines.append(
                f"| {technique_label(t)} | {Q:g} | "
                + " | ".join(cols(p))
                + " | "
                + " | ".join(cols(c, True))
                + f" | {change} | {outcome} |"
            )
    return "\n".join(lines) + "\n"


def _observations(paper: list[CaseData], conv: list[CaseData]) -> list[str]:
    """Plain-words lines on the three observations the N most affects, with numbers from
    both discretizations at the highest Q both have: hovering (IRS matching), the gap of low
    complexity to matching, and the order general <= matching <= no IRS."""
    from pipeline.report.claims import SLOW_FRACTION_OF_VE, _speed_profile

    def at(cases, t, Q):
        return next((c for c in cases if c.technique == t and c.Q_mbit == Q), None)

    Qs = sorted({c.Q_mbit for c in paper} & {c.Q_mbit for c in conv})
    if not Qs:
        return []
    Q = Qs[-1]
    out = []
    mp, mc = at(paper, "matching", Q), at(conv, "matching", Q)
    if mp is not None and mc is not None:
        v_e, (vp,), (sp,) = _speed_profile([mp])
        _, (vc,), (scv,) = _speed_profile([mc])

        finite = scv < 0.5 * sp
        out.append(
            f"- Hovering at high Q (Figs. 3-5): at Q = {Q:g} Mbit IRS matching spends "
            f"{100 * sp:.0f} % of the mission below V_e/{1 / SLOW_FRACTION_OF_VE:g} with the "
            f"paper's N = {np.asarray(mp.result.T_s).size} (path {path_m(mp):.0f} m, the whole "
            f"budget {budget_m(mp):.0f} m: mean speed {vp:.2f} m/s) and {100 * scv:.0f} % with "
            f"the converged N = {np.asarray(mc.result.T_s).size} (path {path_m(mc):.0f} m, mean "
            f"speed {vc:.2f} m/s; V_me = {mc.V_me:.2f} m/s). "
            + (
                "The hovering comes from the finite N: given a longer path, the UAV keeps "
                "flying near the UEs at about V_me instead of hovering, at "
                f"{100 * (mc.result.energy_j - mp.result.energy_j) / mp.result.energy_j:+.1f} % "
                "energy."
                if finite
                else "The hovering does not come from the finite N."
            )
        )
    lp, lc = at(paper, "low_complexity", Q), at(conv, "low_complexity", Q)
    if None not in (mp, mc, lp, lc):
        gp = (lp.result.energy_j - mp.result.energy_j) / mp.result.energy_j
        gc = (lc.result.energy_j - mc.result.energy_j) / mc.result.energy_j
        out.append(
            f"- Low complexity against IRS matching at Q = {Q:g} Mbit: {100 * gp:+.1f} % with "
            f"the paper's N, {100 * gc:+.1f} % with the converged N. Algorithm 2 places its own "
            f"segments (its path, {path_m(lc):.0f} m, is not held by N), so the smaller gap "
            "with the paper's N "
            + (
                "is an effect of the finite N holding back matching."
                if gc > gp
                else "is not an effect of the finite N."
            )
        )
    order = []
    for name, cases in (("paper", paper), ("converged", conv)):
        e = [at(cases, t, Q) for t in ("general", "matching", "no_irs")]
        if None not in e:
            g, m, z = (c.result.energy_j for c in e)
            order.append(
                f"{name} N: {g:.0f} <= {m:.0f} <= {z:.0f} J"
                + ("" if g <= m * (1 + ORDER_RTOL) and m <= z * (1 + ORDER_RTOL) else " (violated)")
            )
    if order:
        out.append(
            f"- General <= matching <= no IRS at Q = {Q:g} Mbit: "
            + "; ".join(order)
            + " (every Q: the claims table)."
        )
    return out


def discretization_section(
    data: dict, claims: list, drawn: dict, sources: dict, out: Path
) -> list[str]:
    """The lines of report.md's section on the discretization: what it is, both figures,
    the measured table (paper against converged at every Q of Fig. 7), and each checked
    claim of Sec. V (pipeline/report/claims.py) under both discretizations, with the claims
    that change named in plain words.  ``data``: the report's figure data (``fig4``,
    ``fig6``, ``fig7``, ``discretization``, ``fig7_converged``); ``claims``: the claims
    under the paper's discretization."""
    from pipeline.report.claims import NO_DATA, PASS, Claim, paper_claims

    conv = [c for c in data.get("fig7_converged") or [] if setting(c) == CONVERGED]
    L = [
        "## The discretization N: which results depend on it",
        "",
        "The paper fixes Delta_max = 1 m but never states N, the number of path segments. "
        "Every segment is at most Delta_max long, so the path can be at most N Delta_max "
        'long. The paper\'s discretization here (`solver.discretization = "paper"`) takes '
        "N = ceil(1.25 L / Delta_max) + 4 K from the initial path's legs L, 328 segments on "
        'the default scenario. `"converged"` (pipeline/solvers/refine.py) refines N by 1.5 '
        "while the path uses more than 90 % of N Delta_max or a segment is at Delta_max, and "
        "stops when the budget is slack and E_tot changed by less than 0.1 %.",
        "",
    ]
    for f in DISCRETIZATION_FIGURES:
        paths = drawn.get(f) or []
        png = next((p for p in paths if p.suffix == ".png"), None)
        if png is None:
            L += [f"*{f}: not drawn: no archived data (study `{sources.get(f, f)}`).*", ""]
            continue
        L += [
            f"![{f}]({relative(png, out)})",
            "",
            f"Data: studies `{sources.get(f, f)}` and `{COMPANION}`."
            if f == "discretization"
            else f"Data: studies `fig7` and `{sources.get(f, f)}`.",
            "",
        ]
    both = data.get("fig7_converged") or []
    if not conv:
        L += [
            "*No archived case of the converged discretization: run "
            "`python -m pipeline run fig7_converged`.*",
            "",
        ]
        return L
    L += [
        "### Paper against converged, per case",
        "",
        "E_tot, the final N, the path length and the wall time of each Fig. 7 case under "
        "both discretizations (the wall times were measured on the machine that ran them; "
        "see each archive's provenance).",
        "",
        measured_table(both),
    ]
    conv_claims = paper_claims(
        [
            c
            for c in conv
            if c.technique == "matching" and c.Q_mbit in {x.Q_mbit for x in data.get("fig4") or []}
        ],
        [c for c in conv if c.Q_mbit in {x.Q_mbit for x in data.get("fig6") or []}],
        conv,
    )
    L += [
        "### The paper's claims under both discretizations",
        "",
        "Each claim of Sec. V that pipeline/report/claims.py checks, with the same "
        "thresholds, on the Fig. 3-7 cases of the paper's discretization and on the same "
        "cases of the converged one (study `fig7_converged`).",
        "",
        "| Figure | The paper says | paper N | converged N | Ours, converged N |",
        "|---|---|---|---|---|",
    ]
    changed: list[tuple[Claim, Claim]] = []
    same: list[tuple[Claim, Claim]] = []
    for p, c in zip(claims, conv_claims, strict=True):
        L.append(
            f"| {p.figure} | {cell(p.paper)} | **{p.verdict}** | **{c.verdict}** | {cell(c.ours)} |"
        )
        if NO_DATA in (p.verdict, c.verdict):
            continue
        (changed if p.verdict != c.verdict else same).append((p, c))
    L += ["", "### In plain words", ""]
    L += _observations(data.get("fig7") or [], conv)
    L.append("")
    if changed:
        for p, _c in changed:
            how = (
                "holds only because N is finite: with a converged N it does not"
                if p.verdict == PASS
                else "fails only because N is finite: with a converged N it holds"
            )
            L.append(f'- "{cell(p.paper)}" {how}.')
    else:
        L.append(
            "- No checked claim changes its verdict with the discretization (the "
            "numbers behind them do, above)."
        )
    if same:
        L.append(
            "- The same verdict under both: "
            + "; ".join(f'"{cell(p.paper)}" ({p.verdict})' for p, _ in same)
            + "."
        )
    L.append("")
    return L
