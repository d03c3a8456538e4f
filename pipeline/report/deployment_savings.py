"""A ``kind = "deployments"`` study from its archives: the energy saving of each technique
against no IRS over the random deployments, its figures and its report.md section.

Per deployment d, technique t and data constraint Q, the saving is
(E_no_irs - E_t) / E_no_irs [-], with E_tot of the archived results.  Only converged,
feasible cases count: a deployment whose case of t (or of no_irs) did not converge (not
converged, solver stopped, infeasible, failed) or is missing is left out of that (t, Q), and
counted there.  The ordering general <= matching <= no_irs is checked per deployment and Q
with the relative tolerance :data:`ORDER_RTOL`.

Reads archives only (:class:`pipeline.report.sources.ArchiveStore`); no solver is imported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.report.sources import ArchiveStore, StudyData
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    TECHNIQUE_COLOR,
    TECHNIQUE_ORDER,
    TECHNIQUE_STYLE,
    pyplot,
    q_colors,
    q_label,
    save_figure,
    technique_label,
)

#: the ordering general <= matching <= no_irs holds at a deployment when each energy is at
#: most the next one times (1 + ORDER_RTOL): the SCA stops when E_tot falls by less than
#: epsilon = 1e-4 per iteration (README, Study files), so two solutions of one problem can
#: differ by about that much; a smaller tolerance would call SCA stopping noise a violation
ORDER_RTOL = 1e-4

#: cases without an archive named in the section (the rest are counted)
MISSING_LISTED = 10

#: percentiles of the saving reported per technique and Q [%]
PERCENTILES = (10, 50, 90)


@dataclass
class DeploymentEnergies:
    """E_tot [J] of the converged cases of a deployments study, and what was left out."""

    study: str
    techniques: list
    Q_values: list
    count: int  # deployments in the study
    energy: dict = field(default_factory=dict)  # (deployment, technique, Q) -> E_tot [J]
    case_ids: dict = field(default_factory=dict)  # (deployment, technique, Q) -> case id
    excluded: dict = field(default_factory=dict)  # (deployment, technique, Q) -> outcome text
    missing: list = field(default_factory=list)  # pipeline.report.sources.Missing

    def saving(self, t: str, Q: float) -> dict:
        """deployment -> (E_no_irs - E_t) / E_no_irs [-], where both converged."""
        out = {}
        for d in range(self.count):
            e0, e = self.energy.get((d, "no_irs", Q)), self.energy.get((d, t, Q))
            if e0 is not None and e is not None:
                out[d] = (e0 - e) / e0
        return out

    def gap(self, Q: float) -> dict:
        """deployment -> E_low_complexity / E_matching - 1 [-], where both converged."""
        out = {}
        for d in range(self.count):
            em, el = self.energy.get((d, "matching", Q)), self.energy.get((d, "low_complexity", Q))
            if em is not None and el is not None:
                out[d] = el / em - 1.0
        return out

    def ordering(self, Q: float) -> tuple[list, list, list]:
        """(deployments where general <= matching <= no_irs holds, those where it fails,
        those not judged because a case of the three did not converge)."""
        holds, fails, unjudged = [], [], []
        for d in range(self.count):
            general, matching, no_irs = (
                self.energy.get((d, t, Q)) for t in ("general", "matching", "no_irs")
            )
            if general is None or matching is None or no_irs is None:
                unjudged.append(d)
            elif general <= matching * (1 + ORDER_RTOL) and matching <= no_irs * (1 + ORDER_RTOL):
                holds.append(d)
            else:
                fails.append(d)
        return holds, fails, unjudged


def energies(data: StudyData, count: int, techniques=None, Q_values=None) -> DeploymentEnergies:
    """The converged energies of ``data`` (the archived cases of a deployments study) by
    deployment (the ``deployment`` of each archive's ``case`` record).  ``techniques`` and
    ``Q_values`` [Mbit]: the study's (default: those archived), so that a technique whose
    archives are all missing is missing, not absent from the study."""
    given = data.techniques if techniques is None else techniques
    ts = [t for t in TECHNIQUE_ORDER if t in given]
    Qs = data.Q_values if Q_values is None else sorted({float(q) for q in Q_values})
    de = DeploymentEnergies(data.name, ts, Qs, count, missing=list(data.missing))
    for c in data.cases:
        d = c.archive.case["deployment"]  # every case of a deployments study has one
        key = (int(d), c.technique, c.Q_mbit)
        de.case_ids[key] = c.case_id
        if c.ok:
            de.energy[key] = float(c.result.energy_j)
        else:
            de.excluded[key] = c.verdict.detail()
    return de


def load(study, out: Path, store: ArchiveStore | None = None) -> DeploymentEnergies:
    """:func:`energies` of ``study`` (a :class:`pipeline.study.schema.Study`) under ``out``."""
    store = store or ArchiveStore(out)
    return energies(
        store.study(study.name, study), study.deployments.count, study.techniques, study.Q_mbit
    )


def _ecdf(ax, values, **kw) -> None:
    v = np.sort(np.asarray(values, dtype=float))
    if len(v):
        ax.step(np.concatenate([[v[0]], v]), np.arange(len(v) + 1) / len(v), where="post", **kw)


def draw(de: DeploymentEnergies, out: Path) -> list[Path]:
    """``figures/<study>_savings``: the ECDF of the saving against no IRS [%] per technique,
    one panel per Q; ``figures/<study>_lc_gap``: the low-complexity gap to matching [%]
    against matching's saving [%], per Q.  Only converged cases (module docstring).  A
    figure whose techniques the study lacks (no IRS and another for the savings, matching and
    low complexity for the gap) is not drawn, and one without any converged pair has no
    legend."""
    plt = pyplot()
    paths = []
    Qs = de.Q_values
    if "no_irs" in de.techniques and any(t != "no_irs" for t in de.techniques):
        paths += _draw_savings(plt, de, Qs, out)
    if {"matching", "low_complexity"} <= set(de.techniques):
        paths += _draw_gap(plt, de, Qs, out)
    return paths


def _draw_savings(plt, de: DeploymentEnergies, Qs, out: Path) -> list[Path]:
    fig, axes = plt.subplots(
        1,
        len(Qs),
        figsize=(COLUMN_IN * max(len(Qs), 1), HEIGHT_IN),
        constrained_layout=True,
        squeeze=False,
        sharey=True,
    )
    for ax, Q in zip(axes[0], Qs, strict=True):
        counts = []
        for t in de.techniques:
            if t == "no_irs":
                continue
            s = de.saving(t, Q)
            counts.append(str(len(s)))
            _ecdf(
                ax,
                [100 * x for x in s.values()],
                color=TECHNIQUE_COLOR[t],
                linestyle=TECHNIQUE_STYLE[t],
                label=technique_label(t),
            )
        ax.axvline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("energy saving vs no IRS [%]")
        # deployments counted per technique (legend order): the others did not converge
        ax.set_title(f"{q_label(Q)}  (n = {' / '.join(counts)})", fontsize=8)
    axes[0][0].set_ylabel("share of deployments")
    handles, labels = axes[0][0].get_legend_handles_labels()
    if labels:  # none when no deployment has a converged pair
        fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=6)
    return save_figure(fig, out, f"{de.study}_savings")


def _draw_gap(plt, de: DeploymentEnergies, Qs, out: Path) -> list[Path]:
    fig, ax = plt.subplots(figsize=(COLUMN_IN, HEIGHT_IN), constrained_layout=True)
    for Q, color in zip(Qs, q_colors(len(Qs)), strict=True):
        gap, sm = de.gap(Q), de.saving("matching", Q)
        ds = [d for d in gap if d in sm]
        ax.scatter(
            [100 * sm[d] for d in ds],
            [100 * gap[d] for d in ds],
            s=10,
            color=color,
            label=f"{q_label(Q)} ({len(ds)})",
        )
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("saving of matching vs no IRS [%]")
    ax.set_ylabel("E_low-complexity / E_matching - 1 [%]")
    ax.legend(fontsize=6)
    return save_figure(fig, out, f"{de.study}_lc_gap")


def _pct(values) -> list[str]:
    if not values:
        return ["-"] * len(PERCENTILES)
    return [f"{x:.2f}" for x in np.percentile(100 * np.asarray(values), PERCENTILES)]


#: what the section and ``run`` say of a study without no-IRS cases
NO_SAVINGS = (
    "Savings against no IRS not computed: the study has no no_irs cases "
    '(add "no_irs" to its techniques).'
)


def ordering_lines(de) -> list[str]:
    """Per Q, whether E(general) <= E(matching) <= E(no IRS) held in each deployment
    (relative tolerance :data:`ORDER_RTOL`), with what was not judged and why: the bullets
    of the report section, also printed by ``run``."""
    out: list[str] = []
    absent = [t for t in ("general", "matching", "no_irs") if t not in de.techniques]
    for Q in de.Q_values:
        if absent:  # the ordering needs all three techniques
            out.append(
                f"- Q = {Q:g} Mbit: general <= matching <= no IRS not judged: the study "
                f"has no {', '.join(absent)} cases."
            )
            continue
        holds, fails, unjudged = de.ordering(Q)
        judged = len(holds) + len(fails)
        share = f"{100 * len(holds) / judged:.0f} %" if judged else "-"
        stopped = sum(
            any((d, t, Q) in de.excluded for t in ("general", "matching", "no_irs"))
            for d in unjudged
        )
        why = (
            f"{stopped} with a case that did not converge, {len(unjudged) - stopped} with a "
            f"case not archived"
        )
        out.append(
            f"- Q = {Q:g} Mbit: general <= matching <= no IRS (relative tolerance "
            f"{ORDER_RTOL:g}) holds in {len(holds)} of {judged} deployments ({share}); "
            f"{len(unjudged)} not judged ({why})."
        )
        for d in fails:
            e = {t: de.energy[(d, t, Q)] for t in ("general", "matching", "no_irs")}
            ids = ", ".join(f"{t} {de.case_ids[(d, t, Q)]}" for t in e)
            out.append(
                f"  - fails at deployment {d}: E = "
                + ", ".join(f"{t} {v:.1f} J" for t, v in e.items())
                + f" ({ids})"
            )
    return out


def section(de: DeploymentEnergies, figures: list[Path], out: Path) -> list[str]:
    """The report.md lines of the study: per technique and Q the median and the 10th/90th
    percentiles of the saving, with how many deployments count and how many were left out;
    the share where general <= matching <= no_irs holds and the deployments (case ids) where
    it fails; the cases left out, by outcome."""
    L = [
        f"## Random deployments: study `{de.study}`",
        "",
        f"{de.count} deployments ({len({d for d, _, _ in de.case_ids})} with an archived "
        f"case). Saving = (E_no_irs - E_t) / E_no_irs of the archived E_tot, "
        f"over the deployments where both cases converged to a feasible result; any other "
        f"case is left out and counted (pipeline/report/deployment_savings.py).",
        "",
    ]
    for p in figures:
        if p.suffix == ".png":
            L += [f"![{p.stem}]({p.relative_to(out)})", ""]
    if "no_irs" not in de.techniques:
        L += [NO_SAVINGS, ""]
    else:
        L += [
            "| Technique | Q [Mbit] | deployments | left out | P10 [%] | median [%] | P90 [%] |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for t in de.techniques:
            if t == "no_irs":
                continue
            for Q in de.Q_values:
                s = de.saving(t, Q)
                p10, p50, p90 = _pct(list(s.values()))
                L.append(
                    f"| {t} | {Q:g} | {len(s)} | {de.count - len(s)} | {p10} | {p50} | {p90} |"
                )
        L.append("")
    L.extend(ordering_lines(de))
    L.append("")
    if de.excluded:
        L += ["Left out (did not converge to a feasible result):", ""]
        L += [
            f"- deployment {d}, {t} Q = {Q:g}: {why} (id {de.case_ids[(d, t, Q)]})"
            for (d, t, Q), why in sorted(de.excluded.items())
        ] + [""]
    if de.missing:
        shown = de.missing[:MISSING_LISTED]
        L += [
            f"Left out: {len(de.missing)} cases have no verified archive (run the study to "
            f"compute them)"
            + (f"; the first {len(shown)}:" if len(shown) < len(de.missing) else ":"),
            "",
        ]
        L += [f"- {m.line()}" for m in shown] + [""]
    return L


def medians(de: DeploymentEnergies) -> dict:
    """(technique, Q) -> median saving [-] (None when no deployment counts)."""
    return {
        (t, Q): (float(np.median(list(de.saving(t, Q).values()))) if de.saving(t, Q) else None)
        for t in de.techniques
        if t != "no_irs"
        for Q in de.Q_values
    }
