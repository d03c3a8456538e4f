"""Sweeps of one or several studies (pipeline/run/sweep.py): each distinct case once, linked
into every study that has it, in order or in parallel."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.store import archive as A
from pipeline.study import cases as C
from pipeline.study.assemble import study_from_dict


@pytest.fixture
def counting(fake_solver):
    """The fake stage, counting the cases it computes (in this process) by (technique, Q)."""
    calls = []

    def stage(technique, sc, Q, options):
        calls.append((technique, float(Q[0])))
        return fake_stage(technique, sc, Q, options)

    fake_solver(stage)
    return calls


def test_same_case_in_another_study_is_linked_not_recomputed(tmp_path, counting):
    assert S.run_study(demo_study(("matching",), (1.0, 2.0), name="a"), tmp_path, rerun="off") == 0
    assert S.run_study(demo_study(("matching",), (2.0, 3.0), name="b"), tmp_path, rerun="off") == 0
    assert counting == [("matching", 1.0), ("matching", 2.0), ("matching", 3.0)]  # Q=2 once
    (a2,) = (tmp_path / "a").glob("matching_Q2_*.mcap")
    b2 = tmp_path / "b" / a2.name
    assert os.path.samefile(a2, b2)  # a hard link: the same file in both study folders
    assert len(list((tmp_path / "b").glob("*.mcap"))) == 2  # b's folder holds all its cases
    log = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [c["obtained"] for c in log["cases"]] == ["linked", "computed"]
    assert log["cases"][0]["outcome"] == "converged"  # the outcome stored in the archive
    assert log["cases"][0]["energy_j"] == A.read_archive(a2).result.energy_j
    assert "from a" in log["cases"][0]["origin"]
    # a third run of b recomputes nothing and says "archived" for both
    assert S.run_study(demo_study(("matching",), (2.0, 3.0), name="b"), tmp_path, rerun="off") == 0
    assert len(counting) == 3
    log = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [c["obtained"] for c in log["cases"]] == ["archived", "archived"]


def test_run_all_plan_is_distinct_cases_longest_first(fake_solver):
    a = demo_study(("general", "matching"), (1.0, 50.0), name="a")
    b = demo_study(("matching",), (50.0, 200.0), name="b")
    per_study, work = S.plan([a, b], parallel=True)
    assert [len(per_study[n]) for n in ("a", "b")] == [4, 2]
    order = [(w.case.technique, w.case.Q_mbit) for w in work]
    # 5 distinct cases (matching Q=50 is shared), most expensive first (a matching case
    # costs ~9x a general one at the same Q)
    assert order == [
        ("matching", 200.0),
        ("matching", 50.0),
        ("matching", 1.0),
        ("general", 50.0),
        ("general", 1.0),
    ]
    shared = work[1]
    assert shared.case.study == "a" and [x.study for x in shared.aliases] == ["b"]
    costs = [S.estimated_cost_s(w.case) for w in work]
    assert costs == sorted(costs, reverse=True)
    # one after another: study order (a's cases as listed, then b's new one)
    _, serial = S.plan([a, b], parallel=False)
    assert [(w.case.study, w.case.technique, w.case.Q_mbit) for w in serial] == [
        ("a", "general", 1.0),
        ("a", "general", 50.0),
        ("a", "matching", 1.0),
        ("a", "matching", 50.0),
        ("b", "matching", 200.0),
    ]


@pytest.mark.parametrize("jobs", [1, 2])
def test_run_all_computes_each_case_once_and_fills_every_folder(
    tmp_path, fake_solver, jobs, capsys
):
    a = demo_study(("matching", "general"), (1.0, 2.0), name="a")
    b = demo_study(("matching",), (2.0, 3.0), name="b")
    assert S.run_studies([a, b], tmp_path, jobs=jobs, rerun="off") == 0
    logs = {n: json.loads((tmp_path / n / "run.json").read_text())["cases"] for n in "ab"}
    how = [c["obtained"] for n in "ab" for c in logs[n]]
    assert how.count("computed") == 5 and how.count("linked") == 1  # 6 cases, 5 distinct
    assert all(c["outcome"] == "converged" for n in "ab" for c in logs[n])
    for n, cases in logs.items():
        for c in cases:
            assert Path(c["archive"]).parent == tmp_path / n and Path(c["archive"]).is_file()
    shared = [c for c in logs["b"] if c["Q_mbit"] == 2.0][0]
    assert shared["obtained"] == "linked"
    assert os.path.samefile(shared["archive"], tmp_path / "a" / Path(shared["archive"]).name)
    out = capsys.readouterr().out
    assert "2 studies: 6 cases, 5 distinct" in out and "(also b)" in out
    # --force: each distinct case recomputed once, and b's link follows the new archive
    assert S.run_studies([a, b], tmp_path, jobs=jobs, force=True, rerun="off") == 0
    logs = {n: json.loads((tmp_path / n / "run.json").read_text())["cases"] for n in "ab"}
    assert [c["obtained"] for n in "ab" for c in logs[n]].count("computed") == 5
    shared = [c for c in logs["b"] if c["Q_mbit"] == 2.0][0]
    assert os.path.samefile(shared["archive"], tmp_path / "a" / Path(shared["archive"]).name)


def test_a_failing_case_is_reported_for_every_study_that_has_it(
    tmp_path, fake_solver, monkeypatch, capsys
):
    monkeypatch.setenv("PIPELINE_FAKE_FAIL_Q", "2.0")
    a = demo_study(("matching",), (1.0, 2.0), name="a")
    b = demo_study(("matching",), (2.0,), name="b")
    assert S.run_studies([a, b], tmp_path, rerun="off") == 1
    assert [
        c["outcome"] for c in json.loads((tmp_path / "b" / "run.json").read_text())["cases"]
    ] == ["failed"]
    err = capsys.readouterr().err
    assert "FAILED matching Q=2" in err and "(a, b)" in err
    assert len(list((tmp_path / "a").glob("*.mcap"))) == 1  # the sweep went on


CONCURRENT = """
import sys
from pathlib import Path
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.run.sweep import run_study
if __name__ == "__main__":  # the Dask workers of jobs > 1 are spawned: they import this file
    name, jobs = sys.argv[2], int(sys.argv[3])
    # the stage travels to the workers with each case
    sys.exit(run_study(demo_study(("matching",), (1.0, 2.0, 3.0), name=name), Path(sys.argv[1]),
                       jobs=jobs, rerun="off", stage=fake_stage))
"""


@pytest.mark.parametrize("names,jobs", [(("demo", "demo"), (1, 2)), (("a", "b"), (2, 1))])
def test_two_concurrent_runs_compute_each_case_once(tmp_path, names, jobs):
    # two real processes at once, the same study (or two studies with the same cases)
    script = tmp_path / "driver.py"
    script.write_text(CONCURRENT)
    env = dict(os.environ, PIPELINE_FAKE_SLEEP_S="0.05", PIPELINE_FAKE_ITERATIONS="8")
    out = tmp_path / "out"
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(out), n, str(j)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for n, j in zip(names, jobs, strict=True)
    ]
    res = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], res
    stdout = "".join(o for o, _ in res)
    computed = [l for l in stdout.splitlines() if l.startswith("[") and "[computed]" in l]
    assert len(computed) == 3, stdout  # 3 distinct cases, each computed by one process
    for n in set(names):
        files = sorted((out / n).glob("*.mcap"))
        assert len(files) == 3 and not list((out / n).glob("*.partial"))
        for f in files:
            arch = A.read_archive(f)  # complete, not corrupt
            assert len(arch.records) == 9 and arch.result.converged
    if names[0] != names[1]:
        for f in (out / "a").glob("*.mcap"):
            assert os.path.samefile(f, out / "b" / f.name)


def test_rate_case_cost_scales_with_positions_times_draws():
    small = study_from_dict({"kind": "rate", "rate": {"points": 5, "draws": 50}}, "f", "f.toml")
    full = study_from_dict({"kind": "rate"}, "f", "f.toml")  # 51 x 2000: ~13 s measured
    (c_small,), (c_full,) = C.expand_study(small), C.expand_study(full)
    assert S.estimated_cost_s(c_full) == pytest.approx(13.26)
    assert S.estimated_cost_s(c_small) == pytest.approx(13.26 * 250 / 102000)


def test_a_second_ctrl_c_while_run_json_is_written_waits_for_it(tmp_path, fake_solver, monkeypatch):
    """A third hostile pass: two Ctrl-Cs 0.02-0.05 s apart left no run.json (the second
    landed in the clean-up before it was written).  The clean-up now holds a second Ctrl-C:
    run.json is written, says interrupted, and the run ends with exit 130."""

    def ctrl_c_in_the_case(technique, *a, **k):
        for r in fake_stage(technique, *a, **k):
            os.kill(os.getpid(), signal.SIGINT)  # the first Ctrl-C, mid-case
            time.sleep(0.5)
            yield r

    real = S._write_run_log

    def second_ctrl_c(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)  # the second, while run.json is being written
        time.sleep(0.2)
        return real(*a, **k)

    fake_solver(ctrl_c_in_the_case)
    monkeypatch.setattr(S, "_write_run_log", second_ctrl_c)
    assert S.run_study(demo_study(), tmp_path, rerun="off") == 130
    log = json.loads((tmp_path / "demo" / "run.json").read_text(encoding="utf-8"))
    assert log["interrupted"] is True and log["complete"] is False
