"""A study with ``[reliability]`` in figures and words (``fig7_reliable``), from archives only.

:func:`load` follows each case's search (pipeline/study/reliability.py) through the archives
under ``--out``: the generator asks for each step's plan and verification, and is answered
with the archived ones (by their ids), so the report reaches exactly the cases and
verifications the run made, and an unfinished search is ``incomplete`` at its first missing
archive.  Nothing is recomputed but the search's own arithmetic on archived numbers.

* ``figures/<study>.{png,pdf}``: left, E_tot against Q per technique at the target (filled
  markers: reliable searches; hollow: a search that ended otherwise) beside chi = 0 (step 0,
  the paper's plan; dotted); right, the price E(target) / E(chi = 0) - 1 [%] against Q;
* :func:`section`: the price of reliability E(target) / E(chi = 0) per technique and Q, the
  margins found per UE, P(Q met) on the fresh flights with its Wilson 95 % interval, the
  steps, the targets (every UE at P >= target on the fresh flights, the steps per search,
  the study's case time against its step 0's) and whether Fig. 7's ranking holds at the
  target.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.report.sources import ArchiveStore, Missing, is_rejected, missing_reason
from pipeline.report.style import (
    COLUMN_IN,
    HEIGHT_IN,
    TECHNIQUE_COLOR,
    TECHNIQUE_MARKER,
    TECHNIQUE_ORDER,
    TECHNIQUE_STYLE,
    pyplot,
    save_figure,
    technique_label,
)
from pipeline.store.archive import ArchiveError
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import axes_label, expand_study, verification_path
from pipeline.study.outcomes import judge_result
from pipeline.study.reliability import (
    AIM_Z,
    STOP_Z,
    Plan,
    Planned,
    Search,
    aim_level,
    search,
    stop_level,
)
from pipeline.study.schema import Study

#: Fig. 7's ranking, most efficient first (Sec. V): general < matching < low complexity < no IRS
FIG7_RANKING = ("general", "matching", "low_complexity", "no_irs")
#: two energies within this fraction are a tie in the ranking [-]: 0.1 % is the spread of
#: the straight-line region, where every technique flies q_0 -> q_F (1248.6-1249.9 J), and
#: ten times the SCA's stopping tolerance epsilon = 1e-4
TIE_RTOL = 1e-3
#: the bar of the fresh check on the Wilson 95 % lower bound (at F = 2,000 flights and P =
#: 0.95 it is 0.940, so 0.93 leaves room for the Monte Carlo error) [-]
WILSON_LOWER_BAR = 0.93
#: the bound on plan-verify steps per search on fig7's Q that the study is held to [-]
STEPS_TARGET = 6
#: the bound on the study's case time against that of its step 0 (fig7's cases) [-]
TIME_RATIO_TARGET = 4.0


@dataclass
class ReliabilityData:
    """The searches of one study, what could not be read, and the times [s] of its plans
    and verifications (archived wall times)."""

    study: Study
    searches: list[Search] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: the archives a search needs that are not there or fail verification (``report``
    #: exits 2 on a rejected one, and on a missing one without ``--allow-missing``)
    missing: list[Missing] = field(default_factory=list)
    plan_s: dict = field(default_factory=dict)  # case id -> its stage's wall time [s]
    verify_s: dict = field(default_factory=dict)  # verification path -> its wall time [s]

    @property
    def name(self) -> str:
        return self.study.name

    def at(self, technique: str, Q: float, axes: tuple = ()) -> Search | None:
        """The search of ``technique`` at ``Q`` [Mbit] and the sweep point ``axes``."""
        for s in self.searches:
            if s.base.technique == technique and s.base.Q_mbit == Q and s.base.axes == axes:
                return s
        return None

    @property
    def points(self) -> list[tuple]:
        """The points of the study's other ``[sweep]`` axes, in run order (``[()]``: none)."""
        return list(dict.fromkeys(s.base.axes for s in self.searches)) or [()]

    @property
    def techniques(self) -> list[str]:
        return [t for t in TECHNIQUE_ORDER if any(s.base.technique == t for s in self.searches)]

    @property
    def Q_values(self) -> list[float]:
        return sorted({s.base.Q_mbit for s in self.searches})


def load(study: Study, out: Path, store: ArchiveStore | None = None) -> ReliabilityData:
    """Every search of ``study`` as far as its archives under ``out`` go (module docstring)."""
    out = Path(out)
    store = store if store is not None else ArchiveStore(out)
    data = ReliabilityData(study)
    rel = study.reliability
    assert rel is not None, "a study with [reliability]"
    digests: dict[str, str] = {}  # plan case id -> the sha256 of its archive

    def lost(case, path, e, what=""):
        data.problems.append(f"{case.label()}{what}: {e}")
        step = f"step {case.step}{what} of its search: " if case.step is not None else ""
        data.missing.append(
            Missing(
                study.name,
                step + missing_reason(path, e) + ("" if step else what),
                case.technique,
                case.Q_mbit,
                case.case_id,
                path,
                rejected=is_rejected(path),
            )
        )

    def planned(case):
        path = store.cases.archived(case)
        try:
            arch = store.read(path)
        except ArchiveError as e:
            lost(case, path, e)
            return None
        res = arch.result
        if res is None:
            data.problems.append(f"{case.label()}: {path}: no result")
            return None
        digests[case.case_id] = str(arch.integrity.get("sha256"))
        data.plan_s[case.case_id] = float(res.wall_time_s)
        v = judge_result(res)
        return Planned(v.outcome, v.detail(), res)

    def verified(req):
        path = verification_path(req.case, req.settings, out)
        try:
            arch = store.read(path)
        except ArchiveError as e:
            lost(req.case, path, e, f" (its verification on the {req.role} flights)")
            return None
        if arch.case.get("source_sha256") != digests.get(req.case.case_id):
            data.problems.append(
                f"{req.case.label()} ({req.role} flights): {path.name} verified another "
                f"archive of the case (stale); run the study again"
            )
            return None
        assert arch.verification is not None
        data.verify_s[str(path)] = float(arch.verification["wall_time_s"])
        return arch.verification

    for base in expand_study(study):
        gen = search(base, rel)
        answer = None
        req = next(gen)
        while True:
            answer = planned(req.case) if isinstance(req, Plan) else verified(req)
            try:
                req = gen.send(answer)
            except StopIteration as stop:
                data.searches.append(stop.value)
                break
    return data


# ------------------------------------------------------------------------------ figure


def draw(d: ReliabilityData, out: Path) -> list[Path]:
    """``figures/<study>.{png,pdf}`` (module docstring); [] without a search."""
    if not d.searches:
        return []
    plt = pyplot()
    fig, (ax, axp) = plt.subplots(
        1, 2, figsize=(2 * COLUMN_IN, HEIGHT_IN * 1.15), constrained_layout=True
    )
    target = d.study.reliability.target if d.study.reliability else 0.95
    styles = ["-", "--", "-.", ":"]
    for (t, axes), ls in (
        ((t, a), styles[i % len(styles)] if len(d.points) > 1 else TECHNIQUE_STYLE.get(t, "-"))
        for t in d.techniques
        for i, a in enumerate(d.points)
    ):
        col, mk = TECHNIQUE_COLOR.get(t, "k"), TECHNIQUE_MARKER.get(t, "o")
        ss = sorted(
            (s for s in d.searches if s.base.technique == t and s.base.axes == axes),
            key=lambda s: s.base.Q_mbit,
        )
        if not ss:
            continue
        label = technique_label(t) + (f", {ss[0].base.axes_label()}" if axes else "")
        zero = [(s.base.Q_mbit, s.steps[0].energy_j) for s in ss if s.steps and s.steps[0].energy_j]
        if zero:
            q0, e0 = zip(*zero, strict=True)
            ax.plot(q0, np.array(e0) / 1e3, ":", color=col, lw=0.8)
        fin = [(s.base.Q_mbit, s.final.energy_j, s.ok) for s in ss if s.final is not None]
        if fin:
            q, e, ok = (np.array(x) for x in zip(*fin, strict=True))
            e = e / 1e3
            ax.plot(q, e, ls, color=col, lw=1.0, label=label)
            ax.plot(q[ok], e[ok], mk, color=col, ms=3.2, ls="none")
            if (~ok).any():
                ax.plot(q[~ok], e[~ok], mk, ls="none", ms=4.5, mfc="white", mec=col, mew=0.8)
        priced = [(s.base.Q_mbit, 100 * (p - 1)) for s in ss if (p := price(s)) is not None]
        if priced:
            qp, pp = zip(*priced, strict=True)
            axp.plot(qp, pp, ls, color=col, lw=1.0, marker=mk, ms=3.2, label=label)
    ax.plot([], [], ":", color="0.4", lw=0.8, label=r"$\chi$ = 0 (step 0)")
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel("Energy $E_{tot}$ [kJ]")
    ax.set_title(f"P(Q met) $\\geq$ {target:g} for every UE (hollow: not reliable)", fontsize=7)
    ax.legend(fontsize=6)
    ax.grid(True, lw=0.3, alpha=0.5)
    axp.set_xscale("log")
    axp.set_xlabel("Data constraint $Q$ [Mbit]")
    axp.set_ylabel(r"price: $E(P \geq$" + f" {target:g}" + r"$) / E(\chi = 0) - 1$ [%]")
    axp.set_title("the energy of reliability (reliable searches)", fontsize=7)
    axp.grid(True, lw=0.3, alpha=0.5)
    return save_figure(fig, out, d.name)


# ------------------------------------------------------------------------------ section


def _v(x, digits=3) -> str:
    return "[" + ", ".join(f"{v:.{digits}g}" for v in np.atleast_1d(x)) + "]"


def price(s: Search) -> float | None:
    """E_tot at the target over E_tot at step 0 (chi as the study gives it) [-]; None for a
    search that is not reliable (its last plan is not at the target)."""
    f = s.final
    if not s.ok or f is None or not s.steps[0].energy_j or f.energy_j is None:
        return None
    return f.energy_j / s.steps[0].energy_j


def ranking_lines(d: ReliabilityData) -> list[str]:
    """Per Q: the techniques ordered by E_tot at chi = 0 and at the target (reliable
    searches only), and whether Fig. 7's ranking holds at the target."""
    ranked = [t for t in FIG7_RANKING if t in d.techniques]
    if len(ranked) < 2:
        return []
    L = []
    held = []
    for axes, Q in ((a, Q) for a in d.points for Q in d.Q_values):
        where = f"Q = {Q:g} Mbit" + (f", {axes_label(axes)}" if axes else "")
        ss = {t: d.at(t, Q, axes) for t in ranked}
        if not all(s is not None and s.ok and s.final is not None for s in ss.values()):
            L.append(f"- {where}: NO DATA (a search is not reliable)")
            continue
        e = {
            t: float(s.final.energy_j or np.nan)
            for t, s in ss.items()
            if s is not None and s.final is not None
        }
        e0 = {t: float(s.steps[0].energy_j or np.nan) for t, s in ss.items() if s is not None}
        by = sorted(ranked, key=lambda t: e[t])
        by0 = sorted(ranked, key=lambda t: e0[t])
        pairs = list(zip(ranked, ranked[1:], strict=False))
        ok = all(e[a] <= e[b] * (1 + TIE_RTOL) for a, b in pairs)
        ok0 = all(e0[a] <= e0[b] * (1 + TIE_RTOL) for a, b in pairs)
        held.append(ok)
        L.append(
            f"- {where}: at the target "
            + " < ".join(f"{technique_label(t)} ({e[t]:.1f} J)" for t in by)
            + (" (Fig. 7's ranking HOLDS)" if ok else " (Fig. 7's ranking DIFFERS)")
            + "; at chi = 0 "
            + " < ".join(technique_label(t) for t in by0)
            + (" (holds)" if ok0 else " (differs)")
        )
    verdict = (
        "NO DATA"
        if not held
        else "HOLDS"
        if all(held)
        else f"DIFFERS at {held.count(False)} of {len(held)} points"
    )
    head = (
        "**Which technique is most reliable per joule?** Fig. 7's ranking ("
        + " < ".join(technique_label(t) for t in ranked)
        + f") at P(Q met) >= target: {verdict} (energies within {100 * TIE_RTOL:g} % are "
        f"ties)."
    )
    return [head, ""] + L + [""]


def section(d: ReliabilityData, figures: list[Path], out: Path) -> list[str]:
    """The report.md lines of one study with ``[reliability]`` (module docstring)."""
    from pipeline.report.markdown import relative

    rel = d.study.reliability
    assert rel is not None
    F = rel.flights
    L = [
        f"## Meeting Q with probability {rel.target:g} (study `{d.name}`)",
        "",
        f"Each case is a search for the per-UE margins chi_k (constraint Q + chi_k, "
        f"Sec. III-B) whose plan meets Q for every UE in {100 * rel.target:g} % of the "
        f"flights, LoS `{rel.los}`, blockage `{rel.blockage}`"
        + (f" ({rel.blockage_cell_m:g} m cells)" if rel.blockage == "static" else "")
        + f" (pipeline/study/reliability.py): plan, fly {F:,} flights (seed {rel.seed}, the "
        f"same at every step), move each margin so that the flights' quantile at 1 - "
        f"{aim_level(rel.target, F):.4f} reaches Q, re-plan from the last plan; stop when "
        f"every UE has P(Q met) >= {stop_level(rel.target, F):.4f} (target + {STOP_Z:g} "
        f"standard errors; the aim is + {AIM_Z:g}), then fly the final plan on {F:,} fresh "
        f"flights (seed {rel.check_seed}). Price: E_tot at the target over E_tot at step 0 "
        f"(the study's own margins). P(Q met): fresh flights, each UE, with its Wilson 95 % "
        f"interval.",
        "",
    ]
    for p in figures:
        if str(p).endswith(".png"):
            L += [f"![{d.name}]({relative(p, out)})", ""]
    swept = len(d.points) > 1 or d.points != [()]
    L += [
        "| technique | "
        + ("point | " if swept else "")
        + "Q [Mbit] | E chi=0 [J] | E target [J] | price | steps | chi_k [Mbit] | "
        "P(Q met) fresh, per UE [95 % interval] | outcome |",
        "|---|" + ("---|" if swept else "") + "---:|---:|---:|---:|---:|---|---|---|",
    ]
    for t, axes, Q in ((t, a, Q) for t in d.techniques for a in d.points for Q in d.Q_values):
        s = d.at(t, Q, axes)
        if s is None:
            continue
        f, c, pr = s.final, s.check, price(s)
        e0 = s.steps[0].energy_j if s.steps else None
        cells = (
            [technique_label(t)]
            + ([axes_label(axes) or "-"] if swept else [])
            + [
                f"{Q:g}",
                f"{e0:.2f}" if e0 else "-",
                f"{f.energy_j:.2f}" if s.ok and f is not None and f.energy_j else "-",
                f"{pr:.4f}" if pr is not None else "-",
                str(len(s.steps)),
                _v(f.chi_mbit, 4) if f is not None else "-",
                (
                    ", ".join(
                        f"{p:.3f} [{lo:.3f}, {hi:.3f}]"
                        for p, lo, hi in zip(c.p_met, c.lower, c.upper, strict=True)
                    )
                    if c is not None
                    else "-"
                ),
                _outcomes.SEARCH_TEXT[s.outcome],
            ]
        )
        L.append("| " + " | ".join(cells) + " |")
    L.append("")
    L += targets_lines(d)
    L += ranking_lines(d)
    bad = [s for s in d.searches if not s.ok]
    if bad:
        L += ["Searches that did not end reliable:", ""]
        L += [f"- {s.base.label()}: {s.text()}" for s in bad] + [""]
    if d.problems:
        L += ["Not read:", ""] + [f"- {p}" for p in d.problems] + [""]
    return L


def targets_lines(d: ReliabilityData) -> list[str]:
    """The study's targets, each judged from the archives (NO DATA without a search)."""
    rel = d.study.reliability
    assert rel is not None
    checked = [s for s in d.searches if s.check is not None]
    n = len(d.searches)
    if not n:
        return ["Targets: NO DATA (no search archived).", ""]
    fresh_ok = sum(bool(np.all(s.check.p_met >= rel.target)) for s in checked if s.check)
    wilson_ok = sum(bool(np.all(s.check.lower >= WILSON_LOWER_BAR)) for s in checked if s.check)
    reliable = sum(s.ok for s in d.searches)
    finished = [s for s in d.searches if s.outcome != _outcomes.INCOMPLETE]
    steps = [len(s.steps) for s in finished]
    # by its rule: the stopping level met (and the loose margins settled) or refined
    cut = [s for s in finished if s.ended_by not in ("met", "refined")]
    base_s = sum(d.plan_s.get(s.base.case_id, 0.0) for s in d.searches)
    plans_s = sum(d.plan_s.values())
    ver_s = sum(d.verify_s.values())
    unfinished = sum(s.outcome == _outcomes.INCOMPLETE for s in d.searches)
    # the study's time is known when every search has ended (else it is a part of it)
    ratio = (plans_s + ver_s) / base_s if base_s > 0 and not unfinished else None
    lo = min((float(np.min(s.check.lower)) for s in checked if s.check), default=None)
    L = [
        "Targets:",
        "",
        f"- every UE at P(Q met) >= {rel.target:g} on the fresh flights: {fresh_ok} of {n} "
        f"searches ({'MET' if fresh_ok == n else 'NOT MET'}); reliable: {reliable} of {n}",
        f"- every UE's Wilson 95 % lower bound >= {WILSON_LOWER_BAR:g} "
        f"({rel.flights:,} fresh flights; implied by the line above at 2,000 flights, not "
        f"at fewer): "
        f"{wilson_ok} of {n} ({'MET' if wilson_ok == n else 'NOT MET'})"
        + (f"; the lowest is {lo:.4f}" if lo is not None else ""),
        (
            f"- plan-verify steps per search: at most {max(steps)}, mean {np.mean(steps):.2f} "
            f"over {len(steps)} finished searches; {len(cut)} ended otherwise than by the "
            f"stopping rule (at reliability.max_steps = {rel.max_steps}, stalled or a failed "
            f"plan) (target: every search ends by its rule within {STEPS_TARGET} steps: "
            f"{'MET' if not cut and max(steps) <= STEPS_TARGET else 'NOT MET'})"
            if steps
            else "- plan-verify steps per search: NO DATA"
        ),
        (
            f"- case time: {plans_s:.1f} s of plans (step 0: {base_s:.1f} s, the cases "
            f"without [reliability]) + {ver_s:.1f} s of verifications = {ratio:.2f} x step "
            f"0's (target <= {TIME_RATIO_TARGET:g} x: "
            f"{'MET' if ratio <= TIME_RATIO_TARGET else 'NOT MET'}); archived wall times of "
            f"each stage and verification, whoever computed them"
            if ratio is not None
            else f"- case time: NO DATA ({unfinished} search(es) not ended)"
        ),
        "",
    ]
    return L
