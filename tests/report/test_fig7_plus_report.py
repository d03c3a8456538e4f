"""The fig7_plus figure and report.md section come from archives only: real solves of a
reduced fig7_plus (IRS matching, Algorithm 2 and its optimised variant at Q = 100 and 300
Mbit) and of fig7_converged (matching at Q = 100), then ``report``."""

from __future__ import annotations

import pytest

from pipeline.run.sweep import run_studies
from pipeline.study.load import load_study

PLUS = """title = "fig7_plus, reduced"
figure = "fig7_plus"
techniques = ["matching", "low_complexity", "low_complexity_speed"]
[sweep]
Q_mbit = [100, 300]
"""
CONVERGED = """title = "fig7_converged, reduced"
figure = "fig7_converged"
techniques = ["matching"]
[sweep]
Q_mbit = [100]
[solver]
discretization = "converged"
"""


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("plus")
    studies, out = root / "studies", root / "out"
    studies.mkdir()
    (studies / "fig7_plus.toml").write_text(PLUS, encoding="utf-8")
    (studies / "fig7_converged.toml").write_text(CONVERGED, encoding="utf-8")
    loaded = [load_study(str(studies / f"{n}.toml")) for n in ("fig7_plus", "fig7_converged")]
    assert run_studies(loaded, out, rerun="off") == 0
    return studies, out


def test_report_has_the_fig7_plus_figure_and_section(tree):
    from pipeline.report import build_report
    from pipeline.report.build import _Report

    studies, out = tree
    assert build_report(out, allow_missing=True, studies_dir=studies) == 0
    assert (out / "figures" / "fig7_plus.png").stat().st_size > 1000
    md = (out / "report.md").read_text()
    sec = md[md.index("## The paper's future work") :]
    sec = sec[: sec.index("\n## ", 3)]
    assert "![fig7_plus](figures/fig7_plus.png)" in sec
    lines = sec.splitlines()
    head = next(i for i, x in enumerate(lines) if x.startswith("| Q [Mbit] | E LC [J] |"))
    rows = lines[head + 2 : head + 4]
    assert [r.split("|")[1].strip() for r in rows] == ["100", "300"]
    assert all(r.count("|") == 15 for r in rows) and not lines[head + 4]  # 14 columns
    # the numbers are the archives': E of the new technique and matching's, per Q
    rep = _Report(out, studies)
    cases = rep.study_cases("fig7_plus")
    for Q, row in zip((100.0, 300.0), rows, strict=True):
        e = {c.technique: c.result.energy_j for c in cases if c.Q_mbit == Q}
        cells = [x.strip() for x in row.split("|")]
        assert float(cells[3]) == pytest.approx(e["low_complexity_speed"], abs=0.006)
        assert float(cells[4]) == pytest.approx(e["matching"], abs=0.006)
    # matching under the converged N only where fig7_converged has it (Q = 100)
    assert rows[0].split("|")[6].strip() != "-" and rows[1].split("|")[6].strip() == "-"
    assert "### The paper's two questions" in sec and "**Optimising the speed**" in sec
    claims = [x for x in sec.splitlines() if x.startswith("| Low complexity")]
    assert len(claims) == 4 and all("**" in x for x in claims)
    assert "E(low_complexity_speed) <= E(low_complexity), at 2 of 2 Q: **holds**" in sec
    assert "At most 3 % above IRS matching under the paper's N, at 2 of 2 Q: **met**" in sec
    # fig7_converged has matching at Q = 100 only: the converged-N checks say so
    assert "under the converged N, at 1 of 2 Q:" in sec


def test_archives_carry_the_search_and_its_certificate(tree):
    """Each iterate of the new technique's archive carries its g and the dual bound of its
    fixed-path problem below its energy; the result is judged converged, verified."""
    from pipeline.report.build import _Report
    from pipeline.report.fig7_plus import certified_gap

    studies, out = tree
    cases = [
        c
        for c in _Report(out, studies).study_cases("fig7_plus")
        if c.technique == "low_complexity_speed"
    ]
    assert len(cases) == 2
    for c in cases:
        assert c.ok and c.result.feasible
        its = c.archive.records
        assert its[0].iteration == 0 and all(it.g is not None and it.g.shape == (3,) for it in its)
        assert all(it.objective_j <= it.energy_j for it in its)
        assert 0.0 <= certified_gap(c) <= 1e-5
        assert c.archive.iterates["g"].iloc[-1].shape == (3,)


def test_fig7_converged_is_optional_for_fig7_plus(tmp_path):
    """Without a run of fig7_converged, fig7_plus is drawn from its own cases and nothing is
    missing; the section says where the converged N's numbers would come from."""
    from pipeline.report.build import _Report
    from pipeline.report.fig7_plus import fig7_plus_section

    studies, out = tmp_path / "studies", tmp_path / "out"
    studies.mkdir()
    (studies / "fig7_plus.toml").write_text(
        PLUS.replace(
            '["matching", "low_complexity", "low_complexity_speed"]',
            '["low_complexity", "low_complexity_speed"]',
        ).replace("[100, 300]", "[10, 150]"),
        encoding="utf-8",
    )
    (studies / "fig7_converged.toml").write_text(CONVERGED, encoding="utf-8")
    assert run_studies([load_study(str(studies / "fig7_plus.toml"))], out, rerun="off") == 0
    rep = _Report(out, studies)
    data = rep.gather(["fig7_plus"])
    assert rep.missing == [] and len(data["fig7_plus"]) == 4
    sec = "\n".join(fig7_plus_section(data["fig7_plus"], {}, rep.sources, out))
    assert "under the paper's N: NO DATA (no Q with both cases archived and converged)" in sec
    assert "E(matching, the converged N) <= E(low_complexity_speed): NO DATA." in sec
    assert "E(low_complexity_speed) <= E(low_complexity), at 2 of 2 Q: **holds**" in sec
    assert "| Low complexity | converged N | NO DATA | run fig7_converged |" in sec
