"""``python -m pipeline report``: every paper figure, the energy table, the convergence figure
and ``<out>/report.md`` (figures, claims vs ours, provenance of each archive), from archives.

Layout under ``out``: ``figures/fig1..fig7.{png,pdf}``, ``figures/convergence.{png,pdf}``,
``energy_table.csv``, ``energy_table.md``, ``report.md``.  A case without a complete archive
is an error naming the study and the case (exit 2) unless ``allow_missing``; then what exists
is drawn and what is missing is listed on stderr and in report.md.
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path
from typing import Any

from pipeline.report.sources import ArchiveStore, CaseData, Missing, source_study
from pipeline.report.style import keep_cache_under
from pipeline.study.figures import DISCRETIZATION_FIGURES
from pipeline.study.figures import REGISTRY as FIGURES
from pipeline.study.schema import ConfigError

EXIT_MISSING = 2

#: the caption of each figure (the paper's, Sec. V, and ours for the extras)
CAPTIONS = {name: fig.caption for name, fig in FIGURES.items()}


def _matching_or_all(cases: list[CaseData]) -> list[CaseData]:
    m = [c for c in cases if c.technique == "matching"]
    return m or cases


class _Report:
    """Gathers the data of every figure once, then draws; keeps what is missing."""

    def __init__(self, out: Path, studies_dir: Path | None = None):
        self.out = Path(out)
        self.store = ArchiveStore(self.out, studies_dir)
        self.studies_dir = self.store.studies_dir
        self.missing: list[Missing] = []
        self.drawn: dict[str, list[Path]] = {}
        self.sources: dict[str, str] = {}

    def src(self, figure: str) -> str:
        return source_study(figure, self.studies_dir)

    def cases(self, figure: str) -> list[CaseData]:
        name = self.src(figure)
        self.sources[figure] = name
        return self.study_cases(name)

    def study_cases(self, name: str) -> list[CaseData]:
        """The archived cases of study ``name``; what is missing is kept."""
        data = self.store.study(name)
        for m in data.missing:
            if m not in self.missing:
                self.missing.append(m)
        return data.cases

    def gather(self, figures) -> dict:
        """Data of each figure (reads every archive it needs, once)."""
        from pipeline.report.sources import map_scenario

        got: dict[str, Any] = {}  # a scenario, a rate curve or cases, by the figure's data
        for f in figures:
            if FIGURES[f].data == "map":
                got[f] = map_scenario(self.store, self.src("fig1"))
                self.sources[f] = self.src("fig1")
            elif FIGURES[f].data == "rate":
                rc, miss = self.store.rate_curve(self.src("fig2"))
                self.sources[f] = self.src("fig2")
                self.missing += [m for m in miss if m not in self.missing]
                got[f] = rc
            elif FIGURES[f].data == "matching":
                got[f] = _matching_or_all(self.cases(f))
            elif FIGURES[f].companion:  # this study's cases and its companion's alike
                own = self.cases(f)
                if FIGURES[f].companion_optional and not _has_run(self.out, FIGURES[f].companion):
                    got[f] = own
                    continue
                keys = {(c.technique, c.Q_mbit) for c in own}
                got[f] = own + [
                    c
                    for c in self.study_cases(FIGURES[f].companion)
                    if (c.technique, c.Q_mbit) in keys
                ]
            else:
                got[f] = self.cases(f)
        return got

    def draw(self, figure: str, data, name: str | None = None) -> list[Path]:
        """Draw ``figure`` from ``data`` with its registered drawer
        (:data:`pipeline.study.figures.REGISTRY`) as ``figures/<name>.{png,pdf}``."""
        name = name or figure
        if data is None or (isinstance(data, list) and not data):
            return []
        module, function = FIGURES[figure].drawer.split(":")
        paths = getattr(importlib.import_module(module), function)(data, self.out, name=name)
        self.drawn[name] = paths
        return paths


def _has_run(out: Path, study: str) -> bool:
    """Whether ``run`` has run study ``study`` into ``out`` (its ``run.json`` is there; a
    folder that ``verify`` or ``export`` made is not a run)."""
    from pipeline.store.casestore import RUN_LOG

    return (out / study / RUN_LOG).is_file()


def hollow_cases(data: dict) -> dict[str, list[str]]:
    """Figure -> one line per case drawn hollow in it (its result did not converge to a
    feasible result): technique, Q, id, outcome in words and E_tot [J]."""
    out = {}
    for f, cases in data.items():
        if not isinstance(cases, list):
            continue
        lines = [
            f"{c.label()}: {c.verdict.detail()}; E_tot = {c.result.energy_j:.6g} J"
            for c in sorted(cases, key=lambda c: (c.technique, c.Q_mbit))
            if isinstance(c, CaseData) and not c.ok
        ]
        if lines:
            out[f] = lines
    return out


def _error_lines(missing: list[Missing]) -> list[str]:
    return [f"error: {m.line()}" for m in missing]


def build_report(out: Path, allow_missing: bool = False, studies_dir: Path | None = None) -> int:
    """Regenerate every figure, table and ``<out>/report.md`` from the archives under ``out``.

    Returns 0, or 2 if an archive (or a study file) is missing, incomplete (``.partial``) or
    unreadable and not ``allow_missing``; nothing is written then.  ``studies_dir``: where
    the study files are (default: the bundled ``pipeline/studies/``).  With ``allow_missing``
    the figures are drawn from what exists and the missing cases are listed on stderr and in
    report.md (exit 0).
    """
    from pipeline.report.claims import outcome_notes, paper_claims
    from pipeline.report.discretization import discretization_section
    from pipeline.report.energy import write_energy_table
    from pipeline.report.markdown import relative, write_report_md
    from pipeline.report.verification import (
        ROBUSTNESS_STUDY,
        chi_is_the_axis,
        delivery_section,
        draw_robustness,
        read_verifications,
        robustness_section,
    )

    t0 = time.perf_counter()
    rep = _Report(out, studies_dir)
    # ours on the discretization N are drawn when their studies are there and have been run
    # (`run paper` then `report` draws the paper's figures alone, as before; a study of ours
    # that has a folder under --out but not all its archives is reported missing)
    try:
        figures = [
            f
            for f, fig in FIGURES.items()
            if fig.always
            or (rep.store.load(rep.src(f)) is not None and _has_run(rep.out, rep.src(f)))
        ]
        data = rep.gather(figures)
        # like those on the discretization: a deployments study that has a folder under
        # --out but not all its archives is reported missing
        deployment_studies = _deployment_studies(rep)
        for st in deployment_studies:
            rep.missing += rep.store.study(st.name, st).missing
        # a study with [reliability] that has been run: its searches, followed through the
        # archives (a step not there, or corrupt, is missing like any case)
        searched = _reliability_data(rep)
        for d in searched:
            rep.missing += [m for m in d.missing if m not in rep.missing]
    except ConfigError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_MISSING
    rejected = [m for m in rep.missing if m.rejected]
    if rejected:  # a corrupt archive, or one that is another case, is never served
        for line in _error_lines(rejected):
            print(line, file=sys.stderr)
        print(
            f"error: {len(rejected)} archive(s) failed verification; rerun their studies "
            f"(python -m pipeline run STUDY --out {out}) to move them aside and recompute",
            file=sys.stderr,
        )
        return EXIT_MISSING
    if rep.missing and not allow_missing:
        for line in _error_lines(rep.missing):
            print(line, file=sys.stderr)
        print(
            f"error: {len(rep.missing)} archive(s) missing; run the studies named above "
            f"(python -m pipeline run STUDY --out {out}) or pass --allow-missing",
            file=sys.stderr,
        )
        return EXIT_MISSING
    verifs, v_left_out = read_verifications(rep.out, rep.store)  # `verify` archives, if any
    v_rejected = [p for p in v_left_out if p.startswith("rejected: ")]
    if v_rejected:  # a corrupt verification archive is never served either
        for line in v_rejected:
            print(f"error: {line}", file=sys.stderr)
        print(
            f"error: {len(v_rejected)} verification archive(s) failed verification; rerun "
            f"python -m pipeline verify STUDY --out {out} --force",
            file=sys.stderr,
        )
        return EXIT_MISSING
    keep_cache_under(rep.out)  # before matplotlib is first imported
    for f in figures:
        rep.draw(f, data[f])
    # the robustness figures sweep one margin for every UE (a per-UE chi is not on its axis)
    robust = [x for x in verifs if x.study == ROBUSTNESS_STUDY and isinstance(x.chi, float)]
    robust_drawn = draw_robustness(robust, rep.out) if robust and chi_is_the_axis(robust) else {}
    rep.drawn.update(robust_drawn)
    verification_md = delivery_section(verifs, v_left_out) + robustness_section(
        robust, robust_drawn, lambda p: relative(p, rep.out)
    )
    sca_studies = list(
        dict.fromkeys(rep.sources[f] for f in ("fig3", "fig4", "fig5", "fig6", "fig7"))
    )
    sca_studies += [
        rep.sources[f] for f in (*DISCRETIZATION_FIGURES, "fig7_plus") if f in rep.sources
    ]
    all_cases = [c for s in dict.fromkeys(sca_studies) for c in rep.store.study(s).cases]
    csv, md, table = write_energy_table(all_cases, rep.out)
    claims = paper_claims(data["fig4"], data["fig6"], data["fig7"])
    section = (
        discretization_section(data, claims, rep.drawn, rep.sources, rep.out)
        if all(f in data for f in DISCRETIZATION_FIGURES)
        else []
    )
    if "fig7_plus" in data:
        from pipeline.report.fig7_plus import fig7_plus_section

        section += fig7_plus_section(data["fig7_plus"], rep.drawn, rep.sources, rep.out)
    notes = outcome_notes(all_cases)
    deployment_md = _deployment_sections(rep, deployment_studies)
    deployment_md += _reliability_sections(rep, searched)
    elapsed = time.perf_counter() - t0
    report = write_report_md(
        rep.out,
        rep.drawn,
        rep.sources,
        CAPTIONS,
        md,
        csv,
        claims,
        notes,
        rep.missing,
        rep.store,
        data.get("fig2"),
        elapsed,
        hollow=hollow_cases(data),
        sections=section + verification_md + deployment_md,
    )
    for m in rep.missing:
        print(f"missing: {m.line()}", file=sys.stderr)
    n_fig = sum(1 for p in rep.drawn.values() if p)
    print(
        f"report: {n_fig} figures, {len(table)} cases in the energy table, "
        f"{rep.store.n_read} archives read, {len(verifs)} verifications, "
        f"{time.perf_counter() - t0:.1f} s -> {report}"
    )
    for c in claims:
        print(f"  {c.verdict:<8} {c.paper}")
    return 0


def _deployment_studies(rep: _Report) -> list:
    """Every random-deployment study (kind = "deployments") that has been run into
    ``rep.out`` (its run.json is there: :func:`_has_run`; ``run paper`` does not run them)."""
    found = []
    for path in sorted(rep.studies_dir.glob("*.toml")):
        if not _has_run(rep.out, path.stem):
            continue
        study = rep.store.load(path.stem)
        if study is not None and study.kind == "deployments":
            found.append(study)
    return found


def _reliability_data(rep: _Report) -> list:
    """The searches of every study with ``[reliability]`` that has been run into ``rep.out``
    (its run.json is there, or archives in its folder), read from the archives
    (pipeline/report/reliability.load)."""
    from pipeline.report import reliability as R

    found = []
    for path in sorted(rep.studies_dir.glob("*.toml")):
        folder = rep.out / path.stem
        # run (its run.json), or its archives there without one (a run killed before it
        # wrote run.json): the searches are followed through the archives either way
        if not (_has_run(rep.out, path.stem) or any(folder.glob("*.mcap"))):
            continue
        study = rep.store.load(path.stem)
        if study is not None and study.reliability is not None:
            found.append(R.load(study, rep.out, rep.store))
    return found


def _reliability_sections(rep: _Report, searched: list) -> list[str]:
    """Figures and report.md lines of the studies with ``[reliability]``
    (:func:`_reliability_data`)."""
    from pipeline.report import reliability as R

    lines = []
    for d in searched:
        paths = R.draw(d, rep.out)
        if paths:
            rep.drawn[d.name] = paths
        lines += R.section(d, paths, rep.out)
    return lines


def _deployment_sections(rep: _Report, studies: list) -> list[str]:
    """Figures and report.md lines of the random-deployment ``studies``."""
    from pipeline.report import deployment_savings as D

    lines = []
    for study in studies:
        de = D.load(study, rep.out, rep.store)
        lines += D.section(de, D.draw(de, rep.out), rep.out)
    return lines


def figures_of_study(study_name: str, studies_dir: Path | None = None) -> list[str]:
    """The figures whose data come from study ``study_name`` (their registered sources)."""
    return [f for f in FIGURES if source_study(f, studies_dir) == study_name]


def draw_study(
    study_name, out: Path, allow_missing: bool = True, studies_dir: Path | None = None
) -> list[Path]:
    """Draw the figure(s) of one study from its archives under ``out``; returns the paths.

    ``study_name``: a study name (its file is read from ``studies_dir``) or a
    :class:`pipeline.study.schema.Study` (its cases are used as given, e.g. after ``--set``).

    A paper study (fig1..fig7) redraws the figures that use it (e.g. ``fig3`` also draws
    Figs. 4-5 when there is no fig4/fig5 study file).  Any other study file whose ``figure``
    key names a paper figure is drawn as ``figures/<study>_<figure>.{png,pdf}``.  Missing
    cases are left out with a line on stderr; with ``allow_missing=False`` they raise
    :class:`FileNotFoundError` naming the study and case.
    """
    given = None
    if not isinstance(study_name, str):
        given, study_name = study_name, study_name.name
    keep_cache_under(out)
    rep = _Report(out, studies_dir)
    if given is not None and given.kind == "sca":
        rep.store.study(study_name, given)  # cached: every figure of it uses these cases
    figs = figures_of_study(study_name, rep.studies_dir)
    names = {f: f for f in figs}
    if not figs:
        study = given if given is not None else rep.store.load(study_name)
        fig = getattr(study, "figure", "") if study is not None else ""
        if fig in FIGURES:
            figs, names = [fig], {fig: f"{study_name}_{fig}"}
            rep.sources[fig] = study_name
    data = {}
    for f in figs:
        if FIGURES[f].data == "map" and (given is not None or names[f] != f):  # this scenario
            study = given if given is not None else rep.store.load(study_name)
            assert study is not None  # given, or names[f] != f: loaded above
            data[f] = study.scenario.to_dict()
            rep.sources[f] = study_name
        elif names[f] != f:  # a non-paper study drawn as one figure
            cases = rep.store.study(study_name, given)
            rep.missing += cases.missing
            data[f] = (
                _matching_or_all(cases.cases) if FIGURES[f].data == "matching" else cases.cases
            )
        else:
            data.update(rep.gather([f]))
    if rep.missing:
        if not allow_missing:
            raise FileNotFoundError("; ".join(m.line() for m in rep.missing))
        for m in rep.missing:
            print(f"missing: {m.line()}", file=sys.stderr)
    paths = []
    for f in figs:
        paths += rep.draw(f, data[f], names[f])
    return paths
