"""The discretization figures and report.md section come from archives only: fake-solver
archives of the bundled fig7, fig7_converged and discretization studies (the fake stage
ignores the option; the report reads the setting from each archive's solver options)."""

from __future__ import annotations

import pytest

from pipeline.run.sweep import run_studies
from pipeline.study.load import load_study


@pytest.fixture
def out(tmp_path, fake_solver):
    studies = [
        load_study(n)
        for n in (
            "fig1",
            "fig3",
            "fig4",
            "fig5",
            "fig6",
            "fig7",
            "fig7_converged",
            "discretization",
        )
    ]
    assert run_studies(studies, tmp_path, rerun="off") == 0
    return tmp_path


def test_report_has_the_discretization_figures_and_section(out, capsys):
    from pipeline.report import build_report

    assert build_report(out, allow_missing=True) == 0  # fig2 (a rate study) is not run here
    for f in ("discretization", "fig7_converged"):
        assert (out / "figures" / f"{f}.png").stat().st_size > 1000
    md = (out / "report.md").read_text()
    sec = md[md.index("## The discretization N") :]
    assert "![discretization](figures/discretization.png)" in sec
    assert "![fig7_converged](figures/fig7_converged.png)" in sec
    assert "| Figure | The paper says | paper N | converged N | Ours, converged N |" in sec
    for claim in (
        "communicates on a fixed location",
        "E(general) <= E(matching) <= E(no IRS)",
        "close to IRS matching at high Q",
    ):
        row = next(x for x in sec.splitlines() if claim in x and x.startswith("| fig"))
        assert row.count("**") == 4, row  # a verdict under each discretization
    assert "### In plain words" in sec
    # the measured table: one row per technique and Q with both settings
    rows = [x for x in sec.splitlines() if x.startswith("| IRS matching | 600 |")]
    assert len(rows) == 1 and rows[0].count("|") == 14  # 13 columns
    # the energy table tells fig7's and fig7_converged's cases apart
    table = (out / "energy_table.md").read_text().splitlines()
    assert table[0].startswith("| solver.N_headroom | solver.discretization | Q [Mbit] |")


def test_discretization_figure_marks_the_converged_result(out):
    from pipeline.report.build import _Report
    from pipeline.report.discretization import CONVERGED, PAPER, budget_m, setting

    data = _Report(out).gather(["discretization"])["discretization"]
    paper = [c for c in data if setting(c) == PAPER]
    conv = [c for c in data if setting(c) == CONVERGED]
    assert len(paper) == 30 and {c.study for c in paper} == {"discretization"}
    # the companion study gives one converged case per technique and Q of the N sweep
    assert sorted((c.technique, c.Q_mbit) for c in conv) == sorted(
        {(c.technique, c.Q_mbit) for c in paper}
    )
    assert {c.study for c in conv} == {"fig7_converged"}
    assert all(budget_m(c) > 0 for c in data)
