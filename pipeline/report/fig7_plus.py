"""The paper's future work, measured: Fig. 7 with ``low_complexity_speed`` (Algorithm 2 with
an optimised speed profile and transmit points, solvers/lowcomplexity_speed.py) and the
report.md section that answers the two questions Sec. V leaves open, from archives only:
study ``fig7_plus`` (the paper's N) and, where it has been run, ``fig7_converged`` (IRS
matching under the converged N)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.report.claims import CLOSE_RTOL, NO_DATA, low_complexity_gap
from pipeline.report.discretization import CONVERGED, PAPER, energy_series, setting
from pipeline.report.energy import _ordered
from pipeline.report.markdown import relative
from pipeline.report.sources import CaseData
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    TECHNIQUE_STYLE,
    pyplot,
    save_figure,
    technique_label,
)

LCS = "low_complexity_speed"
#: the targets of the technique: within this fraction of matching's E_tot at every Q [-],
#: in at most this fraction of matching's case time [-]
ENERGY_TARGET = 0.03
TIME_TARGET = 0.1
#: E(low_complexity_speed) may exceed E(low_complexity) by the paper candidate's certified
#: gap and the loiters' turning points only, each a few 1e-6 on fig7 [-]: the search starts
#: where Algorithm 2's plan is feasible (docs/design.md section 11)
ORDER_RTOL = 1e-5


def draw_fig7_plus(cases: list[CaseData], out: Path, name: str = "fig7_plus") -> list[Path]:
    """Fig. 7 (E_tot [kJ] against Q [Mbit]) with the optimised low-complexity line, under the
    paper's N; IRS matching under the converged N (study fig7_converged) thin and dotted
    where archived.  Cases that did not end ``converged`` are hollow markers."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_IN, 1.2 * HEIGHT_IN), constrained_layout=True)
    for t in _ordered(c.technique for c in cases):
        energy_series(
            ax, cases, t, PAPER, TECHNIQUE_STYLE.get(t, "-"), 1.1, 3.0, technique_label(t)
        )
        if t == "matching":
            label = technique_label(t) + " (converged N)"
            energy_series(ax, cases, t, CONVERGED, ":", 0.8, 2.4, label)
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel("UAV energy consumption [kJ]")
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.legend(loc="outside lower center", ncol=2, fontsize=5.5, frameon=False)
    return save_figure(fig, out, name)


def _by(cases, technique, s=PAPER) -> dict[float, CaseData]:
    return {c.Q_mbit: c for c in cases if c.technique == technique and setting(c) == s}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.2f} %"


def _rel(a: CaseData | None, b: CaseData | None) -> float | None:
    """(E_a - E_b) / E_b [-], or None when either is missing or not converged."""
    if a is None or b is None or not (a.ok and b.ok):
        return None
    return a.result.energy_j / b.result.energy_j - 1.0


def certified_gap(c: CaseData) -> float:
    """(E_tot - dual bound) / E_tot [-] of the plan's fixed-path problem: its last iterate's
    ``energy_j`` and ``objective_j`` (solvers/speedprofile.py)."""
    it = c.archive.records[-1]
    return (it.energy_j - it.objective_j) / it.energy_j


def fig7_plus_section(cases: list[CaseData], drawn: dict, sources: dict, out: Path) -> list[str]:
    """report.md's section on the optimised low-complexity algorithm: the figure, the table
    per Q (energies, gaps to matching under both N, times, the search's g), the paper's two
    questions answered, its claim on low complexity judged for both algorithms, and the
    targets and invariants checked, every number from the archives in ``cases`` (the
    fig7_plus cases and fig7_converged's matching cases of the same Q)."""
    L = [
        "## The paper's future work: low complexity with an optimised speed and g",
        "",
        "Sec. V leaves two questions about Algorithm 2 open: its speed (it flies at V_e and "
        'hovers, "it can be further improved by optimizing the speed of UAV for the low '
        'data constraint region") and the transmit points g_k(f) ("determining the optimal '
        'g_k(f) is itself another area of study"). Technique `low_complexity_speed` '
        "(pipeline/solvers/lowcomplexity_speed.py) keeps Algorithm 2's closed-form points "
        "and TSP tour and optimises both: the speed and time split on the fixed path to a "
        "certified optimum (a Lagrangian dual bound, pipeline/solvers/speedprofile.py), "
        "and g in [0, 1]^K by a compass search. Its plans are feasible points of (P7) "
        "(matching's rates, each UE on its best IRS per segment) and are verified like "
        "every stage. They are not bound by N (like Algorithm 2's): where a segment gets "
        "more time than it needs at V_me, the UAV flies at V_me back and forth at its start, "
        "on legs of up to Delta_max, turning about every Delta_max / V_me seconds. That "
        "is the least power, P(V_me) against P(0) for hovering, and it pays only because the "
        "power model eq. (11) has no acceleration or turning cost; at high Q most of the "
        "saving below is 1 - P(V_me)/P(0).",
        "",
    ]
    paths = drawn.get("fig7_plus") or []
    png = next((p for p in paths if p.suffix == ".png"), None)
    if png is not None:
        L += [
            f"![fig7_plus]({relative(png, out)})",
            "",
            f"Data: studies `{sources.get('fig7_plus', 'fig7_plus')}` and `fig7_converged` "
            "(IRS matching under the converged N, where archived).",
            "",
        ]
    lcs, lc, m = _by(cases, LCS), _by(cases, "low_complexity"), _by(cases, "matching")
    m_conv = _by(cases, "matching", CONVERGED)
    if not lcs:
        return L + [
            "*No archived case of `low_complexity_speed`: run `python -m pipeline run fig7_plus`.*",
            "",
        ]
    Qs = sorted(lcs)
    L += [
        "| Q [Mbit] | E LC [J] | E LC speed [J] | E matching, paper N [J] | vs matching, "
        "paper N | E matching, converged N [J] | vs matching, converged N | LC vs "
        "matching, converged N | certified gap | g | search moves | time LC speed "
        "[s] | time matching [s] | ratio |",
        "|" + "---|" * 14,
    ]
    rows = []
    for Q in Qs:
        c, a, mp, mc = lcs[Q], lc.get(Q), m.get(Q), m_conv.get(Q)
        g = c.archive.records[-1].g
        t_ratio = c.result.wall_time_s / mp.result.wall_time_s if mp is not None else None
        rows.append((Q, c, a, mp, mc, t_ratio))
        L.append(f"| {Q:g} | {a.result.energy_j:.2f} | " if a is not None else f"| {Q:g} | - | ")
        L[-1] += (
            f"{c.result.energy_j:.2f} | {mp.result.energy_j:.2f} | {_pct(_rel(c, mp))} | "
            if mp is not None
            else f"{c.result.energy_j:.2f} | - | - | "
        )
        L[-1] += (
            f"{mc.result.energy_j:.2f} | {_pct(_rel(c, mc))} | {_pct(_rel(a, mc))} | "
            if mc is not None
            else "- | - | - | "
        )
        L[-1] += (
            f"{certified_gap(c):.1e} | "
            f"{', '.join(f'{x:.3g}' for x in g) if g is not None else '-'} | "
            f"{c.result.iterations} | {c.result.wall_time_s:.3f} | "
            + (f"{mp.result.wall_time_s:.2f} | {t_ratio:.3f} |" if mp is not None else "- | - |")
        )
    L += [""]
    L += _answers(rows, lc)
    L += _claims(cases, m_conv)
    L += _targets(rows)
    return L


def _answers(rows, lc) -> list[str]:
    """The paper's two questions, answered from each case's iterates: iteration 0 is the
    paper's g on Algorithm 2's path with the optimised speed profile, the last the searched
    g."""
    L = ["### The paper's two questions", ""]
    speed, points = [], []
    for Q, c, a, _mp, _mc, _r in rows:
        first, last = c.archive.records[0], c.archive.records[-1]
        if a is not None and a.ok and c.ok:
            speed.append((Q, 1.0 - first.energy_j / a.result.energy_j))
            points.append((Q, 1.0 - last.energy_j / first.energy_j))
    if not speed:
        return L + ["*No Q with both low-complexity techniques converged.*", ""]
    L += [
        "- **Optimising the speed** on Algorithm 2's own path and transmit points (the "
        "paper's g) saves, per Q [Mbit]: "
        + ", ".join(f"{Q:g}: {100 * s:.1f} %" for Q, s in speed)
        + f" of Algorithm 2's E_tot (largest {100 * max(s for _, s in speed):.1f} % at Q = "
        f"{max(speed, key=lambda x: x[1])[0]:g}).",
        "- **Optimising g_k** on top of that saves a further "
        + ", ".join(f"{Q:g}: {100 * s:.1f} %" for Q, s in points)
        + ".",
        "",
    ]
    return L


def _claims(cases, m_conv) -> list[str]:
    """The paper's claim "low complexity is close to matching at high Q" for both
    algorithms, under the paper's N and the converged N (claims.py's threshold)."""
    L = [
        '### "Low complexity is close to IRS matching at high Q", for both algorithms',
        "",
        f"The claim of Fig. 7 as pipeline/report/claims.py judges it (|gap| <= "
        f"{100 * CLOSE_RTOL:g} % at the highest Q), with Algorithm 2 and with its optimised "
        "variant in the place of low complexity.",
        "",
        "| algorithm | matching under | verdict | ours |",
        "|---|---|---|---|",
    ]
    paper_m = [c for c in cases if setting(c) == PAPER]
    for t in ("low_complexity", LCS):
        for label, ms in (("paper N", paper_m), ("converged N", list(m_conv.values()))):
            pool = [c for c in paper_m if c.technique == t] + [
                c for c in ms if c.technique == "matching"
            ]
            if label == "converged N" and not m_conv:
                L.append(f"| {technique_label(t)} | {label} | {NO_DATA} | run fig7_converged |")
                continue
            claim = low_complexity_gap(pool, technique=t)
            L.append(f"| {technique_label(t)} | {label} | **{claim.verdict}** | {claim.ours} |")
    return L + [
        "",
        "A gap beyond the limit in either direction DIFFERS: a negative one means the "
        "algorithm needs less energy than the SCA of IRS matching.",
        "",
    ]


def _budget_used(c: CaseData) -> bool:
    """Whether an SCA case's path uses its whole budget N Delta_max (within 1 %)."""
    q = np.asarray(c.result.q_m, float)
    length = float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())
    return length >= 0.99 * len(c.result.T_s) * float(c.value("scenario.Delta_max"))


def _targets(rows) -> list[str]:
    """The targets (at most ENERGY_TARGET above matching at every Q under both N, at most
    TIME_TARGET of its case time) and the invariants E(LCS) <= E(LC) and E(matching) <=
    E(LCS), checked on the Q where both cases converged (n of m said); where the second
    fails by more than the SCA's own stopping tolerance (``solver.epsilon`` of the matching
    case), both plans are listed, with whether matching's path used its budget."""
    L = ["### Targets and invariants", ""]
    m = len(rows)
    for label, col in (("the paper's N", 3), ("the converged N", 4)):
        gaps: list[tuple[float, float]] = []
        for r in rows:
            g = _rel(r[1], r[col])
            if g is not None:
                gaps.append((r[0], g))
        if not gaps:
            L.append(
                f"- At most {100 * ENERGY_TARGET:g} % above IRS matching under {label}: "
                f"{NO_DATA} (no Q with both cases archived and converged)."
            )
            continue
        hi = max(gaps, key=lambda x: x[1])
        lo = min(gaps, key=lambda x: x[1])
        met = all(g <= ENERGY_TARGET for _, g in gaps)
        L.append(
            f"- At most {100 * ENERGY_TARGET:g} % above IRS matching under {label}, at "
            f"{len(gaps)} of {m} Q: **{'met' if met else 'missed'}**; (E_LC_speed - "
            f"E_matching) / E_matching runs from {_pct(lo[1])} (Q = {lo[0]:g} Mbit) to "
            f"{_pct(hi[1])} (Q = {hi[0]:g} Mbit)."
        )
    ratios = [(r[0], r[5]) for r in rows if r[5] is not None]
    if ratios:
        worst = max(ratios, key=lambda x: x[1])
        met = all(x <= TIME_TARGET for _, x in ratios)
        L.append(
            f"- Case time at most {TIME_TARGET:g} of IRS matching's under the paper's N, at "
            f"{len(ratios)} of {m} Q (wall times as each archive recorded them): "
            f"**{'met' if met else 'missed'}** (largest ratio {worst[1]:.3f}, at Q = "
            f"{worst[0]:g} Mbit)."
        )
    pairs = [(Q, _rel(c, a)) for Q, c, a, *_ in rows if _rel(c, a) is not None]
    above = [(Q, g) for Q, g in pairs if g is not None and g > ORDER_RTOL]
    if not pairs:
        L.append(f"- E(low_complexity_speed) <= E(low_complexity): {NO_DATA}.")
    else:
        L.append(
            f"- E(low_complexity_speed) <= E(low_complexity), at {len(pairs)} of {m} Q: "
            + (
                "**holds**."
                if not above
                else "**fails** at " + ", ".join(f"Q = {Q:g} ({_pct(g)})" for Q, g in above) + "."
            )
        )
    for label, col in (("the paper's N", 3), ("the converged N", 4)):
        both = [(r[0], r[1], r[col]) for r in rows if _rel(r[1], r[col]) is not None]
        if not both:
            L.append(f"- E(matching, {label}) <= E(low_complexity_speed): {NO_DATA}.")
            continue
        beats = [
            (Q, c, mc)
            for Q, c, mc in both
            if (_rel(c, mc) or 0.0) < -float(mc.value("solver.epsilon"))
        ]
        if not beats:
            L.append(
                f"- E(matching, {label}) <= E(low_complexity_speed) within the SCA's "
                f"tolerance epsilon, at {len(both)} of {m} Q: **holds**."
            )
            continue
        L += [
            f"- E(matching, {label}) <= E(low_complexity_speed), at {len(both)} of {m} Q: "
            "**fails** at "
            + ", ".join(f"Q = {Q:g} Mbit ({_pct(_rel(c, mc))})" for Q, c, mc in beats)
            + ". Where matching's path uses its whole budget N Delta_max, N limits the SCA "
            "(the optimised plan is not bound by N); elsewhere Algorithm 1 stopped at a local "
            "optimum. Both plans, each verified against (P7) (`solver.initial = "
            '"low_complexity_speed"` starts the SCA through the optimised transmit points):',
            "",
            "| Q [Mbit] | low_complexity_speed | outcome | matching | outcome | "
            "matching's budget N Delta_max |",
            "|---|---|---|---|---|---|",
        ]
        L += [
            f"| {Q:g} | `{c.path.parent.name}/{c.path.name}` | {c.verdict.detail()} | "
            f"`{mc.path.parent.name}/{mc.path.name}` | {mc.verdict.detail()} | "
            f"{'used' if _budget_used(mc) else 'slack'} |"
            for Q, c, mc in beats
        ]
        L.append("")
    return L + [""]
