"""Is Q really met? The verification archives of ``python -m pipeline verify`` in the report.

Reads ``<out>/<study>/verify/*.mcap`` only (verified like every archive,
:func:`pipeline.store.archive.read_archive`), never a solver.  A verification whose source archive
is gone or was recomputed since (its sha256 digest differs from the one the verification
recorded) is stale: it is listed, not drawn.

* :func:`delivery_section`: per study, P(delivered >= Q) of the worst UE per case and
  setting, with its standard error.
* For the ``robustness`` study (:data:`ROBUSTNESS_STUDY`), three figures and the table behind
  the second: (a) P(Q met) against Q per technique at chi = 0, one panel per LoS/blockage
  setting; (b) the smallest swept chi with P(Q met) >= :data:`TARGET` for every UE, per
  technique and Q, with its energy cost; (c) the ECDF of the data delivered to the worst UE
  in one high-Q case per technique at chi = 0, with Q marked.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.report.style import (
    COLUMN_IN,
    TECHNIQUE_COLOR,
    TECHNIQUE_MARKER,
    TECHNIQUE_ORDER,
    TECHNIQUE_STYLE,
    pyplot,
    save_figure,
    technique_label,
)
from pipeline.store import archive as _archive
from pipeline.store.casestore import CaseStore
from pipeline.study.cases import VERIFY_DIR, id_from_filename, id_from_metadata
from pipeline.study.outcomes import INFEASIBLE, judge_result

#: the study whose verifications make the robustness figures
ROBUSTNESS_STUDY = "robustness"
#: the P(Q met) a margin chi must reach for every UE [-]
TARGET = 0.95
#: the setting of the headline numbers (the issue's: LoS and blockage both realistic)
HEADLINE = ("geometric", "static")
SETTINGS_ORDER = [
    ("fixed", "independent"),
    ("fixed", "static"),
    ("geometric", "independent"),
    ("geometric", "static"),
]


@dataclass
class Verification:
    """One verification archive read back (``v`` is its ``/verify/delivered`` message)."""

    study: str
    path: Path
    case: dict
    v: dict
    #: the verified case's scenario (the archive's scenario record) [SI units]
    scenario: dict | None = None

    @property
    def technique(self) -> str:
        return self.v["technique"]

    @property
    def Q(self) -> float:
        return float(np.max(self.v["Q_mbit"]))

    @property
    def chi(self) -> float | tuple:
        """The plan's margin chi [Mbit]: a float (every UE alike) or one per UE (a tuple)."""
        c = self.v["chi_mbit"]
        return tuple(float(x) for x in c) if isinstance(c, tuple) else float(c)

    @property
    def chi_max(self) -> float:
        """The largest margin of :attr:`chi` [Mbit] (chi itself when one number)."""
        c = self.chi
        return c if isinstance(c, float) else max(c)

    @property
    def chi_text(self) -> str:
        c = self.chi
        return f"{c:g}" if isinstance(c, float) else "[" + ", ".join(f"{x:.3g}" for x in c) + "]"

    @property
    def chi_key(self) -> tuple:
        """A sort key of :attr:`chi` (one number before per-UE lists)."""
        c = self.chi
        return (0, (c,)) if isinstance(c, float) else (1, c)

    @property
    def source(self) -> str:
        """The id of the verified case (two points of a swept study share technique, Q and
        chi but not this)."""
        return str(self.case.get("source_case_id") or self.case.get("source_archive", ""))

    @property
    def setting(self) -> tuple[str, str]:
        return (self.v["settings"]["los"], self.v["settings"]["blockage"])

    @property
    def worst(self) -> int:
        """The UE with the lowest P(Q met) (ties: the lowest mean / Q)."""
        v = self.v
        return int(np.lexsort((v["mean_mbit"] / v["Q_mbit"], v["p_met"]))[0])

    @property
    def p_min(self) -> float:
        return float(self.v["p_met"][self.worst])

    @property
    def p_min_se(self) -> float:
        return float(self.v["p_met_se"][self.worst])

    @property
    def flights(self) -> int:
        return int(self.v["settings"]["flights"])


def _source_record(src: Path, note) -> tuple:
    """(sha256 digest, Verdict) of the plan archive ``src``, (None, None) if it is missing,
    fails verification, or is named by the id of an older identity (it held the package
    version: not the plan run writes now, so its verification is stale)."""
    if not os.path.lexists(src):
        return None, None
    note(src)
    try:
        meta, res = _archive.read_verified(src)
        current = id_from_metadata(meta["case"], meta["scenario"], meta["provenance"])
        digest = (
            meta[_archive.INTEGRITY_RECORD]["sha256"] if current == id_from_filename(src) else None
        )
        return digest, judge_result(res)
    except (_archive.ArchiveError, KeyError, TypeError, ValueError):
        return None, None


def read_verifications(out: Path, store=None) -> tuple[list[Verification], list[str]]:
    """Every verification archive under ``out`` that verifies and whose source archive is
    the one it verified, one per case and setting (:func:`_one_per_key`); and one line per
    archive left out (rejected, stale, superseded, or the verification of an infeasible
    plan: one that misses Q in closed form already says nothing about the channel).  The
    verifications of reliability searches (``reliability`` in their ``case`` record) are left
    to their study's section (pipeline/report/reliability.py); a corrupt one is rejected here
    like any other.
    ``store`` (a report/sources.ArchiveStore): every file read is counted there."""
    out = Path(out)
    note = store.note_read if store is not None else (lambda path: None)
    found, problems = [], []
    sources: dict[Path, tuple] = {}  # source archive -> (sha256 digest, its Verdict)
    cases = CaseStore(out)
    for path in sorted(out.glob(f"*/{VERIFY_DIR}/*.mcap")):
        note(path)
        try:
            arch = _archive.read_archive(path)
        except _archive.ArchiveError as e:
            problems.append(f"rejected: {e}")
            continue
        if arch.case.get("reliability"):  # a search's: its study's section reads it
            continue  # (pipeline/report/reliability.py), by the search's own ids
        # the plan this study reads (its own folder's, else the same case id archived under
        # another study's: CaseStore.archived), which must be the one verified (its digest)
        name = str(arch.case.get("source_archive", ""))
        src = cases.archived_named(path.parent.parent.name, name) if name else path.parent.parent
        if src not in sources:
            sources[src] = _source_record(src, note)
        digest, verdict = sources[src]
        if digest is None or digest != arch.case.get("source_sha256"):
            problems.append(
                f"stale: {path}: its source archive {src.name} is missing or was "
                f"recomputed since; run verify again"
            )
            continue
        if verdict.outcome == INFEASIBLE:  # misses Q in closed form: not a robustness datum
            problems.append(
                f"infeasible plan: {path}: its source case {src.name} misses a "
                f"constraint of the original problem ({verdict.detail()}); not drawn"
            )
            continue
        if arch.verification is None:  # an archive of another kind (a plan) in the folder
            problems.append(f"rejected: {path}: not a verification archive")
            continue
        found.append(
            Verification(path.parent.parent.name, path, arch.case, arch.verification, arch.scenario)
        )
    return _one_per_key(found, problems)


def _describe(x: Verification) -> str:
    s = x.v["settings"]
    cell = f", {s['blockage_cell_m']:g} m cells" if s.get("blockage_cell_m") is not None else ""
    return f"{x.path.name} ({int(s['flights'])} flights, seed {s['seed']}{cell})"


def _one_per_key(found: list[Verification], problems: list[str]):
    """One verification per study, verified case and LoS/blockage setting (a case fixes the
    technique, Q and chi; two points of a swept study are two cases): of several (``verify``
    run again with other flights, seed or cell size) the one with the most flights, then the newest;
    the others are listed, not drawn (drawing all of them would double points and fill table cells
    from whichever file sorts first)."""
    groups: dict[tuple, list] = {}
    for x in found:
        groups.setdefault((x.study, x.source, x.setting), []).append(x)
    kept = []
    for xs in groups.values():
        xs.sort(
            key=lambda x: (int(x.v["settings"]["flights"]), x.path.stat().st_mtime_ns, x.path.name),
            reverse=True,
        )
        kept.append(xs[0])
        problems += [
            f"superseded: {_describe(x)}: the report draws {_describe(xs[0])}" for x in xs[1:]
        ]
    kept.sort(key=lambda x: x.path)
    return kept, problems


#: z of the two-sided 95 % interval the report gives where the binomial standard error is 0
_Z95_REPORT = 1.959964


def _pct(p: float, se: float, flights: int) -> str:
    """P(Q met) with its binomial standard error.  At p = 0 or 1 the standard error is 0,
    which would claim certainty from F flights; the report then gives the Wilson score bound
    of the 95 % interval instead (at p = 1: 1 / (1 + z^2/F); at p = 0: its complement)."""
    if 0.0 < p < 1.0:
        return f"{p:.3f} ± {se:.3f}"
    bound = 1.0 / (1.0 + _Z95_REPORT**2 / flights)
    return f"1.000 (95 % >= {bound:.3f})" if p >= 1.0 else f"0.000 (95 % <= {1.0 - bound:.3f})"


#: a value in the "point" column longer than this is cut [chars]
POINT_VALUE_MAX = 24


def _points(vs: list[Verification]) -> dict[str, str]:
    """Per verified case id, the values of the solver and scenario keys in which the study's
    verified cases differ (chi_mbit has its own column), e.g. ``solver.no_fly = [[50, 50,
    10]]``, each value cut at :data:`POINT_VALUE_MAX` characters; in a deployments study the
    deployment's number instead of its layout."""
    from pipeline.study.cases import axes_value_text

    def flat(x):
        d = {f"solver.{k}": v for k, v in (x.case.get("solver") or {}).items() if k != "chi_mbit"}
        d.update({f"scenario.{k}": v for k, v in (x.scenario or {}).items()})
        return d

    by_case = {x.source: x for x in vs}
    flats = {c: flat(x) for c, x in by_case.items()}
    keys = sorted({k for f in flats.values() for k in f})
    differ = [k for k in keys if len({repr(f.get(k)) for f in flats.values()}) > 1]
    out = {}
    for c, f in flats.items():
        dep = by_case[c].case.get("deployment")
        if dep is not None:
            out[c] = f"deployment {dep}"
            continue
        parts = []
        for k in differ:
            t = axes_value_text(f.get(k))
            parts.append(f"{k} = {t if len(t) <= POINT_VALUE_MAX else t[:POINT_VALUE_MAX] + '...'}")
        out[c] = ", ".join(parts)
    return out


def delivery_section(verifs: list[Verification], problems: list[str]) -> list[str]:
    """The report.md section on every verified study (empty if there are none)."""
    if not verifs and not problems:
        return []
    L = [
        "## Is Q really met? Delivered data under instantaneous channels",
        "",
        "Each plan flown through random channels by `python -m pipeline verify` "
        "(pipeline/model/delivery.py): small-scale fading per segment with the optimal phases, LoS "
        "probability `fixed` (the closed form's p_U, p_I) or `geometric` (eq. (6) at q[n]), "
        "blockage `independent` per segment or `static` per flight and cell of a square grid "
        "(its side is given per study). "
        "P(Q met) is the fraction of flights that delivered at least Q to the UE with the "
        "lowest such fraction (± its binomial standard error; at 0 or 1, where that is 0, "
        "the Wilson bound of its 95 % interval); mean/plan is that UE's mean "
        "delivered data over its closed-form plan.",
        "",
    ]
    for study in sorted({x.study for x in verifs}):
        vs = [x for x in verifs if x.study == study]
        settings = [s for s in SETTINGS_ORDER if any(x.setting == s for x in vs)]
        flights = sorted({int(x.v["settings"]["flights"]) for x in vs})
        cell_sizes = sorted(
            {
                float(x.v["settings"]["blockage_cell_m"])
                for x in vs
                if x.v["settings"].get("blockage_cell_m") is not None
            }
        )
        cell_txt = (
            f"; static blockage cells of {', '.join(f'{c:g}' for c in cell_sizes)} m"
            if cell_sizes
            else ""
        )
        keys = sorted(
            {
                (
                    TECHNIQUE_ORDER.index(x.technique) if x.technique in TECHNIQUE_ORDER else 99,
                    x.technique,
                    x.Q,
                    x.chi_key,
                    x.source,
                )
                for x in vs
            }
        )
        chi_of = {x.source: x.chi_text for x in vs}
        # a swept study may verify several cases of one technique, Q and chi: a case column
        shared = len({k[:4] for k in keys}) < len(keys)
        points = _points(vs) if shared else {}
        L += [
            f"### Study `{study}`",
            "",
            f"{len(vs)} verifications, {', '.join(map(str, flights))} flights each{cell_txt}.",
            "",
            "| technique | Q [Mbit] | chi [Mbit] | "
            + ("case | point | " if shared else "")
            + " | ".join(f"{los}/{bl}: P(Q met), mean/plan" for los, bl in settings)
            + " |",
            "|---|---:|---:|" + ("---|---|" if shared else "") + "---|" * len(settings),
        ]
        for _o, t, Q, _chi, case in keys:
            cells = [case, points.get(case, "") or "-"] if shared else []
            for s in settings:
                m = [x for x in vs if (x.source, x.setting) == (case, s)]
                if not m:
                    cells.append("-")
                    continue
                x = m[0]
                k = x.worst
                ratio = x.v["mean_mbit"][k] / x.v["planned_mbit"][k]
                cells.append(f"{_pct(x.p_min, x.p_min_se, x.flights)}, {ratio:.4f}")
            L.append(
                f"| {technique_label(t)} | {Q:g} | {chi_of[case]} | " + " | ".join(cells) + " |"
            )
        L.append("")
    if problems:
        L += ["Left out:", ""] + [f"- {p}" for p in problems] + [""]
    return L


# ------------------------------------------------------------------------- robustness


def _by(vs, **kw):
    return [x for x in vs if all(getattr(x, k) == v for k, v in kw.items())]


def chi_needed(vs: list[Verification], technique: str, Q: float, setting) -> dict:
    """The smallest swept chi whose plan meets Q with P >= TARGET for every UE under
    ``setting``: chi [Mbit] (None if no swept chi does), its P(Q met) (worst UE), the energies
    at chi = 0 and at chi [J] and the energy cost [%]; ``p5_0``: the lowest 5th percentile
    over the UEs at chi = 0, as a fraction of Q [-]; ``max_chi``: the largest chi swept.  The
    swept chi are a grid, so the chi found bounds the margin needed from above."""
    xs = sorted(_by(vs, technique=technique, Q=Q, setting=setting), key=lambda x: x.chi_key)
    base = next((x for x in xs if x.chi == 0.0), None)
    hit = next((x for x in xs if x.p_min >= TARGET), None)
    p5 = float(np.min(base.v["p5_mbit"] / base.v["Q_mbit"])) if base else None
    e0 = float(base.v["energy_j"]) if base else float("nan")
    e = float(hit.v["energy_j"]) if hit else float("nan")
    return {
        "chi": hit.chi_max if hit else None,
        "p": hit.p_min if hit else None,
        "p0": base.p_min if base else None,
        "p0_se": base.p_min_se if base else None,
        "p0_flights": base.flights if base else None,
        "p5_0": p5,
        "E0": e0,
        "E": e,
        "cost_pct": 100.0 * (e / e0 - 1.0) if hit and base else None,
        "max_chi": xs[-1].chi_max if xs else None,
    }


def _techniques(vs):
    return [t for t in TECHNIQUE_ORDER if any(x.technique == t for x in vs)]


def draw_robustness(vs: list[Verification], out: Path) -> dict[str, list[Path]]:
    """Figures (a), (b), (c) of the robustness study (module docstring); returns name -> paths."""
    plt = pyplot()
    drawn = {}
    Qs = sorted({x.Q for x in vs})
    techs = _techniques(vs)
    settings = [s for s in SETTINGS_ORDER if any(x.setting == s for x in vs)]
    # (a) P(Q met) against Q at chi = 0, one panel per setting
    ncol = 2 if len(settings) > 1 else 1
    nrow = (len(settings) + ncol - 1) // ncol
    fig, axes = plt.subplots(
        nrow,
        ncol,
        figsize=(2 * COLUMN_IN, 1.9 * nrow + 0.5),
        sharex=True,
        sharey=True,
        layout="constrained",
        squeeze=False,
    )
    for ax, s in zip(axes.flat, settings, strict=False):
        for t in techs:
            pts = [
                (x.Q, x.p_min, x.p_min_se)
                for Q in Qs
                for x in _by(vs, technique=t, Q=Q, chi=0.0, setting=s)
            ]
            if pts:
                q, p, se = map(np.array, zip(*pts, strict=True))
                ax.errorbar(
                    q,
                    p,
                    yerr=se,
                    color=TECHNIQUE_COLOR[t],
                    ls=TECHNIQUE_STYLE[t],
                    marker=TECHNIQUE_MARKER[t],
                    ms=3,
                    capsize=2,
                    label=technique_label(t),
                )
        ax.axhline(TARGET, color="0.5", lw=0.6, ls=":")
        ax.set_title(f"LoS {s[0]}, blockage {s[1]}")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("Data constraint $Q$ [Mbit]")
    for ax in axes[:, 0]:
        ax.set_ylabel(r"P(Q met), worst UE, $\chi$ = 0")
    for ax in list(axes.flat)[len(settings) :]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc="outside upper center", ncol=len(techs), fontsize=6, frameon=False
    )
    drawn["robustness_a"] = save_figure(fig, out, "robustness_a")
    # (b) chi needed for P >= TARGET under the headline setting, with the energy cost
    s = HEADLINE if HEADLINE in settings else settings[-1]
    fig, ax = plt.subplots(figsize=(COLUMN_IN, 2.6), layout="constrained")
    width = 0.8 / max(len(techs), 1)
    max_chi = max(x.chi_max for x in vs)
    for i, t in enumerate(techs):
        for j, Q in enumerate(Qs):
            r = chi_needed(vs, t, Q, s)
            x = j + (i - (len(techs) - 1) / 2) * width
            h = r["chi"] if r["chi"] is not None else max(max_chi, 1.0) * 1.1
            ax.bar(
                x,
                h,
                width * 0.9,
                color=TECHNIQUE_COLOR[t],
                hatch=None if r["chi"] is not None else "//",
                edgecolor="white" if r["chi"] is not None else "k",
                label=technique_label(t) if j == 0 else None,
            )
            txt = f"{r['cost_pct']:+.1f}%" if r["cost_pct"] is not None else f">{max_chi:g}"
            if h == 0.0:  # chi = 0 suffices: a mark on the axis instead of an empty bar
                ax.plot(
                    [x],
                    [0.0],
                    marker=TECHNIQUE_MARKER[t],
                    color=TECHNIQUE_COLOR[t],
                    ms=3,
                    clip_on=False,
                )
            ax.text(x, h, txt, ha="center", va="bottom", fontsize=4.5, rotation=90)
    ax.set_xticks(range(len(Qs)), [f"{Q:g}" for Q in Qs])
    ax.set_xlabel("Data constraint $Q$ [Mbit]")
    ax.set_ylabel(rf"$\chi$ for P(Q met) $\geq$ {TARGET:g} [Mbit]")
    ax.set_ylim(0, max(max_chi, 1.0) * 1.45)
    ax.set_title(f"LoS {s[0]}, blockage {s[1]}; label: energy cost", fontsize=7)
    ax.legend(fontsize=5.5, ncol=2, loc="upper left")
    drawn["robustness_b"] = save_figure(fig, out, "robustness_b")
    # (c) ECDF of the worst UE's delivered data in the highest-Q case at chi = 0
    Qmax = Qs[-1]
    fig, ax = plt.subplots(figsize=(COLUMN_IN, 2.4), layout="constrained")
    for t in techs:
        for x in _by(vs, technique=t, Q=Qmax, chi=0.0, setting=s):
            d = np.sort(x.v["delivered_mbit"][:, x.worst])
            ax.step(
                d,
                np.arange(1, d.size + 1) / d.size,
                where="post",
                color=TECHNIQUE_COLOR[t],
                ls=TECHNIQUE_STYLE[t],
                label=f"{technique_label(t)} (UE {x.worst + 1})",
            )
    ax.axvline(Qmax, color="k", lw=0.8)
    ax.text(Qmax, 0.02, f" Q = {Qmax:g}", fontsize=6)
    ax.set_xlabel("Delivered data [Mbit]")
    ax.set_ylabel("ECDF over flights")
    ax.set_title(rf"$Q$ = {Qmax:g} Mbit, $\chi$ = 0, LoS {s[0]}, blockage {s[1]}", fontsize=7)
    ax.legend(fontsize=5.5)
    ax.grid(alpha=0.3)
    drawn["robustness_c"] = save_figure(fig, out, "robustness_c")
    return drawn


def chi_is_the_axis(vs: list[Verification]) -> bool:
    """Whether each technique, Q, chi and setting has one verified case: the robustness
    figures and table compare the chi of one plan family, and a study that sweeps another
    key too (``scenario.P_c``, say) would mix the plans of different cases in one row."""
    keys = [(x.technique, x.Q, x.chi, x.setting) for x in vs]
    return len(keys) == len(set(keys))


def robustness_section(vs: list[Verification], drawn: dict, rel) -> list[str]:
    """report.md: the robustness figures, the table behind (b) and the plain statement."""
    if not vs:
        return []
    if not chi_is_the_axis(vs):
        return [
            f"## Robustness: the data margin chi (study `{ROBUSTNESS_STUDY}`)",
            "",
            "Not drawn: the study sweeps a key besides Q and chi, so several cases share "
            "a technique, Q and chi; their P(Q met) is in the delivery table above, one "
            "row per case.",
            "",
        ]
    Qs = sorted({x.Q for x in vs})
    techs = _techniques(vs)
    settings = [s for s in SETTINGS_ORDER if any(x.setting == s for x in vs)]
    L = [f"## Robustness: the data margin chi (study `{ROBUSTNESS_STUDY}`)", ""]
    captions = {
        "robustness_a": "(a) P(Q met) of the worst UE against Q at chi = 0, per "
        "technique; one panel per LoS/blockage setting.",
        "robustness_b": f"(b) The smallest swept chi with P(Q met) >= {TARGET:g} "
        f"for every UE, per technique and Q, labelled with its energy "
        f"cost over chi = 0 (hatched: no swept chi suffices).",
        "robustness_c": "(c) ECDF of the data delivered to the worst UE in the "
        "highest-Q case at chi = 0, per technique; Q marked.",
    }
    for name, paths in drawn.items():
        png = next(p for p in paths if p.suffix == ".png")
        L += [f"![{name}]({rel(png)})", "", captions[name], ""]
    L += [
        "Table behind (b), every setting: P(Q met) of the worst UE and the lowest 5th "
        "percentile of the delivered data over Q at chi = 0; the chi needed [Mbit] (the "
        "smallest swept value that reaches the target, so an upper bound of the margin "
        "needed), P(Q met) there, E_tot at chi = 0 and the energy cost of the margin.",
        "",
        "| LoS/blockage | technique | Q [Mbit] | P(Q met) at chi = 0 | 5th pct / Q at chi = 0 "
        "| chi needed [Mbit] | P at chi | E_tot(chi = 0) [J] | energy cost [%] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in settings:
        for t in techs:
            for Q in Qs:
                r = chi_needed(vs, t, Q, s)
                p0 = "-" if r["p0"] is None else _pct(r["p0"], r["p0_se"], r["p0_flights"])
                chi = f"> {r['max_chi']:g}" if r["chi"] is None else f"{r['chi']:g}"
                p = "-" if r["p"] is None else f"{r['p']:.3f}"
                cost = "-" if r["cost_pct"] is None else f"{r['cost_pct']:+.2f}"
                p5 = "-" if r["p5_0"] is None else f"{r['p5_0']:.3f}"
                L.append(
                    f"| {s[0]}/{s[1]} | {technique_label(t)} | {Q:g} | {p0} | {p5} | {chi} "
                    f"| {p} | {r['E0']:.1f} | {cost} |"
                )
    L += ["", robustness_statement(vs), ""]
    return L


def robustness_statement(vs: list[Verification]) -> str:
    """Whether the IRS techniques are more robust than no IRS under the headline setting,
    in numbers: P(Q met) at chi = 0 and the chi needed, per technique and Q.  'More robust'
    means: at every Q, each IRS technique's P(Q met) at chi = 0 is at least no IRS's, and
    it needs no more margin."""
    settings = {x.setting for x in vs}
    s = HEADLINE if HEADLINE in settings else sorted(settings)[-1]
    Qs = sorted({x.Q for x in vs})
    techs = _techniques(vs)
    if "no_irs" not in techs or len(techs) < 2:
        return "(No IRS and an IRS technique are both needed for the comparison.)"
    rows = {t: [chi_needed(vs, t, Q, s) for Q in Qs] for t in techs}

    def fmt(t):
        parts = []
        for Q, r in zip(Qs, rows[t], strict=True):
            chi = f"> {r['max_chi']:g}" if r["chi"] is None else f"{r['chi']:g}"
            p0 = "-" if r["p0"] is None else f"{r['p0']:.3f}"
            p5 = "-" if r["p5_0"] is None else f"{100 * r['p5_0']:.1f} %"
            parts.append(f"Q = {Q:g}: P = {p0}, 5th pct {p5} of Q, chi = {chi}")
        return f"{technique_label(t)} ({'; '.join(parts)})"

    def worse(a, b):  # a needs more margin than b (None = more than any swept chi)
        ca = float("inf") if a["chi"] is None else a["chi"]
        cb = float("inf") if b["chi"] is None else b["chi"]
        return ca > cb

    irs = [t for t in techs if t != "no_irs"]
    ok = all(
        (a["p0"] or 0.0) >= (b["p0"] or 0.0) and not worse(a, b)
        for t in irs
        for a, b in zip(rows[t], rows["no_irs"], strict=True)
    )
    some = [
        t for t in irs if all(not worse(a, b) for a, b in zip(rows[t], rows["no_irs"], strict=True))
    ]

    def names(ts):
        return ", ".join(technique_label(t) for t in ts) or "no IRS technique"

    def verb(ts, one, many):
        return one if len(ts) <= 1 else many

    p_worse = [
        t
        for t in irs
        if any(
            (a["p0"] or 0.0) < (b["p0"] or 0.0)
            for a, b in zip(rows[t], rows["no_irs"], strict=True)
        )
    ]
    verdict = (
        "Yes: every IRS technique meets Q at least as often as no IRS at chi = 0 and "
        "needs no more margin, at every Q."
        if ok
        else f"Not uniformly: {names(some)} {verb(some, 'needs', 'need')} no more margin "
        f"than no IRS at every Q, and {names(p_worse)} {verb(p_worse, 'meets', 'meet')} "
        f"Q less often than no IRS at chi = 0 at some Q."
    )
    spread = [
        t
        for t in irs
        if all(
            (a["p5_0"] or 0.0) >= (b["p5_0"] or 0.0)
            for a, b in zip(rows[t], rows["no_irs"], strict=True)
        )
    ]
    low = [
        Q
        for Q, a in zip(Qs, rows["no_irs"], strict=True)
        if all(
            (r[Qs.index(Q)]["p5_0"] or 0.0) >= (a["p5_0"] or 0.0)
            for t, r in rows.items()
            if t != "no_irs"
        )
    ]
    tail = (
        f" 5th percentile at chi = 0: {names(spread)} {verb(spread, 'is', 'are')} at least "
        f"as high as no IRS at every Q; every IRS technique is at Q = "
        f"{', '.join(f'{Q:g}' for Q in low) or '(none)'} Mbit."
    )
    return (
        f"**Are the IRS techniques more robust than no IRS?** Under LoS {s[0]}, blockage "
        f"{s[1]} (P(Q met) and 5th percentile of the worst UE at chi = 0; chi needed for "
        f"{TARGET:g} [Mbit]): " + "; ".join(fmt(t) for t in techs) + f". {verdict}{tail}"
    )
