"""Figures draw only converged, feasible cases as filled markers; any other outcome is hollow
and listed under its figure in report.md; the energy table has an outcome column."""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

from pipeline.report import build_report, energy, segments, trajectories
from pipeline.report.sources import CaseData
from pipeline.store import archive as A

SC = {"q_0": [0.0, 0.0], "q_F": [100.0, 0.0], "q_U": [[50.0, 30.0]], "q_I": [[55.0, 30.0]]}


def _case(technique, Q, energy_j, converged=True, status="Solved", feasible=True, residuals=None):
    n = 20
    q = np.column_stack([np.linspace(0, 100, n + 1), np.zeros(n + 1)])
    res = SimpleNamespace(
        q_m=q,
        T_s=np.full(n, 0.3),
        energy_j=energy_j,
        feasible=feasible,
        converged=converged,
        status=status,
        iterations=4,
        residuals=residuals or {"data_mbit": -1e-6},
    )
    its = pd.DataFrame({"iteration": [0, 1, 2], "energy_j": [3 * energy_j, 2 * energy_j, energy_j]})
    arch = SimpleNamespace(scenario=SC, result=res, iterates=its, case={})
    return CaseData("t", technique, Q, f"{technique}{Q:g}", Path("x"), arch)


def _capture(monkeypatch, module):
    """Replace ``module.save_figure``: keep the figure for inspection, write nothing."""
    figs = []
    monkeypatch.setattr(module, "save_figure", lambda fig, out, name: figs.append(fig) or [])
    return figs


def _hollow(line) -> bool:
    """A line whose markers are hollow (no face, or white inside the edge colour)."""
    face = str(line.get_markerfacecolor())
    return face in ("none", "white") and line.get_marker() not in ("", "None", None)


def test_fig7_draws_converged_points_filled_and_the_others_hollow(monkeypatch, tmp_path):
    cases = [
        _case("general", 10, 1000.0),
        _case("general", 50, 1100.0),
        _case("general", 100, 2.3e13, converged=False, status="InsufficientProgress"),
        _case("matching", 10, 1001.0),
        _case("matching", 100, 1600.0, converged=False),
    ]
    figs = _capture(monkeypatch, energy)
    energy.draw_fig7(cases, tmp_path)
    ax = figs[0].axes[0]
    drawn = [
        (l.get_label(), list(l.get_xdata()), _hollow(l)) for l in ax.lines if len(l.get_xdata())
    ]
    filled = {lab: x for lab, x, h in drawn if not h}
    hollow = sorted(x for _lab, xs, h in drawn if h for x in xs)
    assert filled == {"General IRS usage": [10, 50], "IRS matching": [10]}
    assert hollow == [100, 100]
    # a stopped solver's 2.3e13 J does not set the axis: the converged points stay readable
    assert 1.6 < ax.get_ylim()[1] < 10.0  # [kJ]; the hollow 1600 J point is on the axes
    assert "hollow: did not converge" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_line_figures_and_convergence_mark_unconverged_cases_hollow(monkeypatch, tmp_path):
    good, bad = _case("matching", 10, 1000.0), _case("matching", 600, 9000.0, converged=False)
    infeasible = _case("general", 600, 8000.0, feasible=False, residuals={"data_mbit": 2.0})
    for module, draw in ((trajectories, trajectories.draw_fig3), (segments, segments.draw_fig5)):
        figs = _capture(monkeypatch, module)
        draw([good, bad], tmp_path)
        lines = {
            l.get_label(): _hollow(l) for l in figs[0].axes[0].lines if l.get_label()[0] == "$"
        }
        assert lines == {"$Q$ = 10 Mbit": False, "$Q$ = 600 Mbit (not converged)": True}, module
    figs = _capture(monkeypatch, trajectories)
    trajectories.draw_fig6([good, _case("general", 10, 999.0), bad, infeasible], tmp_path)
    labels = {l.get_label(): _hollow(l) for ax in figs[0].axes for l in ax.lines}
    assert labels["General IRS usage (infeasible)"] and labels["IRS matching (not converged)"]
    assert not labels["IRS matching"] and not labels["General IRS usage"]
    figs = _capture(monkeypatch, energy)
    energy.draw_convergence([good, bad], tmp_path)
    ends = [
        (l.get_xdata()[0], _hollow(l)) for l in figs[0].axes[0].lines if len(l.get_xdata()) == 1
    ]
    assert sorted(map(tuple, ends)) == [(2, False), (2, True)]  # the last iterate of each case


def test_convergence_draws_the_coarse_phase_dotted(monkeypatch, tmp_path):
    """Iterates 1-2 of the coarse phase (coarsening 4) and the resampled iterate 3: dotted
    from iteration 0 to 3, solid from 3 on, and a "coarse phase" legend entry."""
    case = _case("matching", 300, 1000.0)
    case.archive.iterates = pd.DataFrame(
        {
            "iteration": [0, 1, 2, 3, 4, 5],
            "energy_j": [3000.0, 1500, 1100, 1120, 1010, 1000],
            "coarsening": [1, 4, 4, 1, 1, 1],
        }
    )
    figs = _capture(monkeypatch, energy)
    energy.draw_convergence([case], tmp_path)
    drawn = {
        l.get_linestyle(): list(l.get_xdata())
        for l in figs[0].axes[0].lines
        if len(l.get_xdata()) > 1
    }
    assert drawn == {":": [0, 1, 2, 3], "-": [3, 4, 5]}
    assert "coarse phase" in [t.get_text() for t in figs[0].legends[0].get_texts()]


def _rewrite_not_converged(path: Path, scratch: Path) -> None:
    """Rewrite the archive at ``path`` with its Result marked not converged (the iteration
    limit), through the real writer, so every reader check still passes."""
    arch = A.read_archive(path)
    tmp = scratch / path.name
    w = A.ArchiveWriter(tmp, arch.case, arch.scenario, arch.provenance, kind="sca")
    for it in arch.records:
        w.on_iterate(it)
    w.on_result(dataclasses.replace(arch.result, converged=False, status="Solved"))
    w.finish()
    os.replace(tmp, path)


def test_report_lists_hollow_cases_under_the_figure_and_in_the_table(tree, tmp_path):
    studies, out = tree
    victim = next((out / "fig7").glob("matching_Q40_*.mcap"))
    cid = victim.stem.rsplit("_", 1)[1]
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    for s in ("fig3", "fig6", "fig7"):
        _rewrite_not_converged(out / s / victim.name, scratch)
    for s in ("fig2",):  # keep the build small
        shutil.rmtree(out / s, ignore_errors=True)
    assert build_report(out, allow_missing=True, studies_dir=studies) == 0
    md = (out / "report.md").read_text(encoding="utf-8")
    fig7 = md.split("### Fig. 7")[1].split("###")[0]
    assert "Drawn hollow" in fig7
    assert f"matching Q = 40 Mbit (id {cid}): not converged: iteration limit reached" in fig7
    assert "Drawn hollow" not in md.split("### Fig. 2")[1].split("###")[0]
    df = pd.read_csv(out / "energy_table.csv", dtype={"case_id": str})
    row = df[df["case_id"] == cid].iloc[0]
    assert row["outcome"] == "not_converged" and "iteration limit" in row["outcome_detail"]
    assert set(df[df["case_id"] != cid]["outcome"]) == {"converged"}
    table = (out / "energy_table.md").read_text(encoding="utf-8")
    assert table.splitlines()[0].endswith("| outcome |")
    q40 = next(l for l in table.splitlines() if l.startswith("| 40 |"))
    assert "not converged" in q40 and "IRS matching: not converged" in q40
    q2 = next(l for l in table.splitlines() if l.startswith("| 2 |"))
    assert q2.endswith("| all converged |")


def test_fig3_of_a_swept_deployment_draws_a_panel_per_point_with_its_ues(monkeypatch, tmp_path):
    """Before: a fig3 study with a scenario.q_U axis drew every line on one map with the first
    point's UEs only, and the legend did not name the axis.  One panel per point now, titled
    by the point (by number when its value is long), each with its own UEs."""
    far = dict(SC, q_U=[[20.0, 70.0], [80.0, 60.0]])
    pts = ((("scenario.q_U", ((50.0, 30.0),)),), (("scenario.q_U", ((20.0, 70.0), (80.0, 60.0))),))
    cases = []
    for axes, sc in zip(pts, (SC, far), strict=True):
        for Q in (10, 100):
            c = _case("matching", Q, 1000.0 + Q)
            cases.append(
                dataclasses.replace(
                    c, axes=axes, archive=SimpleNamespace(**dict(vars(c.archive), scenario=sc))
                )
            )
    figs = _capture(monkeypatch, trajectories)
    trajectories.draw_fig3(cases, tmp_path)
    panels = [ax for ax in figs[0].axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == [
        "scenario.q_U = [[50, 30]]",
        "scenario.q_U = [[20, 70], [80, 60]]",
    ]
    for ax, sc in zip(panels, (SC, far), strict=True):
        ues = sorted(
            (float(l.get_xdata()[0]), float(l.get_ydata()[0]))
            for l in ax.lines
            if l.get_marker() == "o"
        )
        assert ues == sorted(map(tuple, sc["q_U"]))
        assert sum(l.get_label().startswith("$Q$") for l in ax.lines) == 2  # both Q there
    (legend,) = figs[0].legends
    assert [t.get_text() for t in legend.get_texts()][:2] == ["$Q$ = 10 Mbit", "$Q$ = 100 Mbit"]
    long = [(("scenario.q_U", tuple((float(i), 1.0) for i in range(12))),), ()]
    assert trajectories.point_titles(long)[0] == "scenario.q_U: value 1 of 2"
