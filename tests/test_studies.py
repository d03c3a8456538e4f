"""The paper's study files: what each must contain, and that Figs. 3-6
reuse Fig. 7's cases.  The full run is behind the slow marker (minutes of CPU)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.study import cases as C
from pipeline.study.load import STUDIES_DIR, load_study

ROOT = Path(__file__).resolve().parent.parent
TECHNIQUES = {"general", "matching", "low_complexity", "no_irs"}


def _ids(name):
    return {c.case_id for c in C.expand_study(load_study(name))}


def test_the_discretization_studies_sweep_what_the_readme_says():
    d, c = load_study("discretization"), load_study("fig7_converged")
    assert d.techniques == ("general", "matching") and d.Q_mbit == (100.0, 300.0, 600.0)
    assert d.axes == (("solver.N_headroom", (0.0, 0.25, 0.5, 1.0, 2.0)),)
    assert d.solver.discretization == "paper" and c.solver.discretization == "converged"
    f7 = load_study("fig7")
    assert (c.techniques, c.Q_mbit) == (f7.techniques, f7.Q_mbit)


def test_every_paper_study_is_there_and_valid():
    names = sorted(p.stem for p in STUDIES_DIR.glob("fig?.toml"))
    assert names == [f"fig{i}" for i in range(1, 8)]
    kinds = {n: load_study(n).kind for n in names}
    assert kinds == {"fig1": "map", "fig2": "rate", **{f"fig{i}": "sca" for i in range(3, 8)}}
    assert C.expand_study(load_study("fig1")) == []


def test_sweeps_match_the_issue():
    f3, f6, f7 = load_study("fig3"), load_study("fig6"), load_study("fig7")
    assert f3.techniques == ("matching",) and len(f3.Q_mbit) >= 5
    # "from straight line" (SCA reaches the V_e line for Q <= ~30) "to hovering"
    assert min(f3.Q_mbit) <= 30 and max(f3.Q_mbit) >= 200
    for n in ("fig4", "fig5"):
        assert _ids(n) == _ids("fig3")  # the same cases as Fig. 3
    assert set(f6.techniques) == TECHNIQUES and len(f6.Q_mbit) == 2
    assert set(f7.techniques) == TECHNIQUES and len(f7.Q_mbit) >= 8
    assert sorted(f7.Q_mbit) == list(f7.Q_mbit)


def test_figs_3_to_6_are_fig7_cases_computed_once():
    from pipeline.run.sweep import plan

    f7 = _ids("fig7")
    for n in ("fig3", "fig4", "fig5", "fig6"):
        assert _ids(n) <= f7, n
    from pipeline.cli import load_bundled_studies

    paper = load_bundled_studies(paper_only=True)  # run paper
    assert [s.name for s in paper] == [f"fig{i}" for i in range(1, 8)]
    per_study, work = plan(paper, parallel=True)
    assert len(work) == len(f7) + 1 == 37  # + the Fig. 2 rate curve
    assert sum(len(c) for c in per_study.values()) == 63
    # run all: every bundled study, each distinct case once
    everything = load_bundled_studies()
    distinct = set().union(*(_ids(s.name) for s in everything if s.kind in ("sca", "deployments")))
    assert len(plan(everything, parallel=True)[1]) == len(distinct) + 1
    assert len(f7 & _ids("discretization")) == 6  # N_headroom = 0.25 at Q = 100, 300, 600
    assert not f7 & _ids("fig7_converged")  # another discretization: other cases
    # robustness uses the converged discretization: its chi = 0 cases are fig7_converged's
    assert len(_ids("fig7_converged") & _ids("robustness")) == 12  # Q = 50, 100, 300
    assert not f7 & _ids("robustness")


@pytest.mark.slow
def test_run_paper_then_report_from_scratch(tmp_path):
    """The whole paper: every study of Figs. 1-7, every figure (minutes: run with -m slow)."""
    out = tmp_path / "artifacts"
    env = dict(os.environ)
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", "paper", "--out", str(out), "--rerun", "off"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]  # every case of the paper's studies converges
    import json

    for n in [f"fig{i}" for i in range(2, 8)]:
        assert json.loads((out / n / "run.json").read_text())["all_converged"], n
    for n in [f"fig{i}" for i in range(2, 8)]:
        st = load_study(n)
        for c in C.expand_study(st):
            assert c.path(out).is_file(), c.path(out)  # every study folder holds all its cases
    f3 = C.expand_study(load_study("fig3"))[0]
    assert os.path.samefile(f3.path(out), out / "fig7" / f3.filename)
    for f in [f"fig{i}" for i in range(1, 8)]:
        assert (out / "figures" / f"{f}.png").stat().st_size > 1000
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "report", "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "report.md").is_file()
    # a second run paper computes nothing
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", "paper", "--out", str(out), "--rerun", "off"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and "[computed]" not in r.stdout
