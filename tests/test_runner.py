"""Runner: case expansion and ids, skip/force, failures, and a real SIGKILL mid-run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.report.listing import list_studies
from pipeline.run import runner as R
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.store import archive as A
from pipeline.store.casestore import link_archive
from pipeline.study import cases as C
from pipeline.study.assemble import study_from_dict
from pipeline.study.schema import ConfigError


def test_cases_are_techniques_times_sweep_with_content_ids():
    st = demo_study(("matching", "general"), (1.0, 2.5, 4.0))
    cases = C.expand_study(st)
    assert [(c.technique, c.Q_mbit) for c in cases] == [
        ("matching", 1.0),
        ("matching", 2.5),
        ("matching", 4.0),
        ("general", 1.0),
        ("general", 2.5),
        ("general", 4.0),
    ]
    assert np.array_equal(cases[1].Q_vector, [2.5, 2.5, 2.5])  # same Q for all K UEs
    ids = [c.case_id for c in cases]
    assert len(set(ids)) == 6 and all(len(i) == 12 for i in ids)
    assert cases[1].filename == f"matching_Q2.5_{ids[1]}.mcap"
    # stable: same inputs, same id, whatever the study is called or which other cases it has
    again = C.expand_study(demo_study(("general",), (2.5,), name="other"))
    assert again[0].case_id == cases[4].case_id
    # anything that determines the result changes the id
    changed = study_from_dict(
        {"techniques": ["general"], "sweep": {"Q_mbit": [2.5]}, "scenario": {"P_c": 0.05}},
        "x",
        "x.toml",
    )
    assert C.expand_study(changed)[0].case_id != cases[4].case_id
    solver = study_from_dict(
        {"techniques": ["general"], "sweep": {"Q_mbit": [2.5]}, "solver": {"epsilon": 1e-5}},
        "x",
        "x.toml",
    )
    assert C.expand_study(solver)[0].case_id != cases[4].case_id


def test_run_skip_and_force(tmp_path, fake_solver, capsys):
    st = demo_study()
    assert S.run_study(st, tmp_path, rerun="off") == 0
    files = sorted((tmp_path / "demo").glob("*.mcap"))
    assert len(files) == 4 and not list((tmp_path / "demo").glob("*.partial"))
    arch = A.read_archive(files[0])
    assert arch.case["study"] == "demo" and len(arch.records) == 7 and arch.result.converged
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    assert S.run_study(st, tmp_path, rerun="off") == 0
    assert {p: p.stat().st_mtime_ns for p in files} == mtimes  # finished cases skipped
    assert capsys.readouterr().out.count("converged at iteration 6 [archived]") == 4
    time.sleep(0.01)
    assert S.run_study(st, tmp_path, force=True, rerun="off") == 0
    assert all(p.stat().st_mtime_ns != mtimes[p] for p in files)
    log = json.loads((tmp_path / "demo" / "run.json").read_text())
    assert [(c["outcome"], c["obtained"]) for c in log["cases"]] == [("converged", "computed")] * 4
    assert log["all_converged"] and log["outcomes"]["converged"] == 4


def test_a_failing_case_does_not_stop_the_sweep(tmp_path, fake_solver, monkeypatch, capsys):
    monkeypatch.setenv("PIPELINE_FAKE_FAIL_Q", "1.0")
    st = demo_study(("matching",), (1.0, 2.5))
    assert S.run_study(st, tmp_path, rerun="off") == 1
    folder = tmp_path / "demo"
    assert len(list(folder.glob("matching_Q2.5_*.mcap"))) == 1
    assert len(list(folder.glob("matching_Q1_*.mcap.partial"))) == 1
    log = json.loads((folder / "run.json").read_text())
    assert [c["outcome"] for c in log["cases"]] == ["failed", "converged"]
    assert "synthetic numerical failure" in log["cases"][0]["message"]
    assert not log["all_converged"] and log["outcomes"]["failed"] == 1
    assert "FAILED matching Q=1" in capsys.readouterr().err
    monkeypatch.delenv("PIPELINE_FAKE_FAIL_Q")
    assert S.run_study(st, tmp_path, rerun="off") == 0  # redoes only the failed case
    assert not list(folder.glob("*.partial"))


def test_infeasible_result_is_archived_but_fails_the_exit_code(tmp_path, fake_solver):
    import dataclasses

    def infeasible(*a, **k):
        for r in fake_stage(*a, **k):
            yield (
                dataclasses.replace(r, feasible=False, status="infeasible")
                if isinstance(r, A.Result)
                else r
            )

    fake_solver(infeasible)
    st = demo_study(("general",), (3.0,))
    assert S.run_study(st, tmp_path, rerun="off") == 1
    assert len(list((tmp_path / "demo").glob("*.mcap"))) == 1
    assert S.run_study(st, tmp_path, rerun="off") == 1  # still reported when skipped


DRIVER = """
import sys
from pathlib import Path
from pipeline.run.synthetic import demo_study, install_fake_stage
from pipeline.run.sweep import run_study
install_fake_stage()
sys.exit(run_study(demo_study(("matching",), (1.0, 2.0, 3.0)), Path(sys.argv[1]), rerun="off"))
"""


def _start_driver(tmp_path, sleep_s):
    env = dict(os.environ, PIPELINE_FAKE_SLEEP_S=str(sleep_s), PIPELINE_FAKE_ITERATIONS="8")
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    return subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "out")],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(cond, proc, timeout=60.0):
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"driver ended early: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("timeout waiting for the driver")
        time.sleep(0.02)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_run_keeps_finished_cases_and_redoes_only_the_partial(tmp_path, sig, fake_solver):
    folder = tmp_path / "out" / "demo"
    proc = _start_driver(tmp_path, sleep_s=0.1)

    # kill once case 1 is finished and case 2 has written a few iterations
    def ready():
        parts = list(folder.glob("matching_Q2_*.mcap.partial"))
        return (
            len(list(folder.glob("matching_Q1_*.mcap"))) == 1
            and parts
            and parts[0].stat().st_size > 3000
        )

    _wait_for(ready, proc)
    proc.send_signal(sig)
    rc = proc.wait(timeout=30)
    assert rc == (-signal.SIGKILL if sig == signal.SIGKILL else 130)
    if sig == signal.SIGINT:  # the last line says what is on the disk, .partial by name
        (line,) = [ln for ln in proc.stderr.read().splitlines() if ln.startswith("interrupted:")]
        (partial,) = folder.glob("*.mcap.partial")
        assert line == (
            "interrupted: 1 of 3 case(s) archived, 2 without an outcome are "
            f"computed by the next run; left as .partial: {partial}"
        )
    done = list(folder.glob("*.mcap"))
    assert [p.name.split("_")[1] for p in done] == ["Q1"]
    first = A.read_archive(done[0])
    assert len(first.records) == 9 and first.result is not None
    partial = list(folder.glob("*.mcap.partial"))
    assert len(partial) == 1 and "Q2_" in partial[0].name
    with pytest.raises(A.ArchiveError, match="incomplete"):
        A.read_archive(partial[0])
    mtime = done[0].stat().st_mtime_ns
    # rerun (in process, no sleep): case 1 skipped, case 2 redone, case 3 done
    assert (
        S.run_study(demo_study(("matching",), (1.0, 2.0, 3.0)), tmp_path / "out", rerun="off") == 0
    )
    assert done[0].stat().st_mtime_ns == mtime
    assert len(list(folder.glob("*.mcap"))) == 3 and not list(folder.glob("*.partial"))
    log = json.loads((folder / "run.json").read_text())
    assert [(c["outcome"], c["obtained"]) for c in log["cases"]] == [
        ("converged", "archived"),
        ("converged", "computed"),
        ("converged", "computed"),
    ]


def test_list_studies(tmp_path, fake_solver, monkeypatch, capsys):
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "demo.toml").write_text(
        'techniques = ["matching", "general"]\n[sweep]\nQ_mbit = [1.0, 2.5]\n'
    )
    (studies / "bad.toml").write_text('techniques = ["nope"]\n')
    import pipeline.study.load as C

    monkeypatch.setattr(C, "STUDIES_DIR", studies)
    out = tmp_path / "out"
    S.run_study(demo_study(("matching",), (1.0,)), out, rerun="off")
    capsys.readouterr()
    assert list_studies(out) == 2  # the bad study file is reported
    cap = capsys.readouterr()
    row = [l for l in cap.out.splitlines() if l.startswith("demo")][0].split()
    assert row[:5] == ["demo", "sca", "4", "1", "0"]
    col = cap.out.splitlines()[0].split().index("outcomes")
    assert row[col : col + 2] == ["1", "converged"]  # outcomes of its archived cases
    assert "unknown technique 'nope'" in cap.err


def test_list_shows_a_study_run_by_path_from_its_file(tmp_path, fake_solver, capsys):
    """Before: a study run from a file outside the bundled studies was listed with kind
    '?', no case count and '(no study file)'; run.json names its file, which list reads."""
    from pipeline.study.load import load_study

    f = tmp_path / "mine.toml"
    f.write_text('title = "my study"\ntechniques = ["matching"]\n[sweep]\nQ_mbit = [1.0, 2.0]\n')
    out = tmp_path / "out"
    assert S.run_study(load_study(str(f)), out, rerun="off") == 0
    (out / "mine" / next((out / "mine").glob("*.mcap")).name).unlink()
    capsys.readouterr()
    list_studies(out)
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("mine ")]
    assert row.split()[:5] == ["mine", "sca", "2", "1", "0"] and row.endswith("my study")
    f.unlink()  # the file gone: the kind from run.json, and the file named
    list_studies(out)
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("mine ")]
    assert row.split()[:3] == ["mine", "sca", "-"] and f"(study file {f} not found)" in row


def test_rate_study_is_one_archive_on_the_rate_channel(tmp_path):
    st = study_from_dict(
        {
            "kind": "rate",
            "scenario": {"q_U": [[250.0, 0.0]], "q_I": [[245.0, 0.0]]},
            "rate": {"points": 5, "draws": 50},
        },
        "fig2",
        "fig2.toml",
    )
    assert S.run_study(st, tmp_path, rerun="off") == 0
    (p,) = list((tmp_path / "fig2").glob("rate_curve_*.mcap"))
    arch = A.read_archive(p)
    assert arch.case["kind"] == "rate" and arch.result is None
    assert list(arch.rate_curve["uav_x_m"]) == [0.0, 125.0, 250.0, 375.0, 500.0]
    assert (arch.rate_curve["closed_form_mbps"] > 0).all() and arch.rate_info["draws"] == 50


# --------------------------------------------------- run all: each distinct case once

from pipeline.run import sweep as S  # noqa: E402
from pipeline.run.progress import Progress, ProgressObserver  # noqa: E402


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


def test_link_falls_back_to_an_atomic_copy(tmp_path, monkeypatch):
    src = tmp_path / "a" / "x.mcap"
    src.parent.mkdir()
    src.write_bytes(b"archive bytes")

    def no_link(*a, **k):
        raise OSError(18, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", no_link)
    dst = tmp_path / "b" / "x.mcap"
    assert link_archive(src, dst) == "copy"
    assert dst.read_bytes() == b"archive bytes" and not os.path.samefile(src, dst)
    assert sorted(p.name for p in dst.parent.iterdir()) == ["x.mcap"]  # no temp file left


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


def test_progress_observer_feeds_the_bar(tmp_path, fake_solver):
    import io

    st = demo_study(("matching",), (1.0, 2.0), name="fig7")
    log = io.StringIO()
    assert S.run_study(st, tmp_path, rerun="off", progress_stream=log) == 0
    lines = log.getvalue().splitlines()
    q1 = [l for l in lines if "matching Q=1 " in l]
    # not a TTY: one line per event; the iterates of the fake stage: 0..6, E = 150 * sum(T) - 1e-3 i
    assert q1[0].startswith("fig7 0/2: matching Q=1 ") and q1[0].endswith(": started")
    iters = [l for l in q1 if " it " in l and "(result" not in l]
    assert [l for l in q1 if "(result: converged at iteration 6)" in l]  # its outcome
    assert [int(l.split(" it ")[1].split()[0]) for l in iters] == list(range(7))
    arch = A.read_archive(next((tmp_path / "fig7").glob("matching_Q1_*.mcap")))
    assert iters[-1].endswith(f"E={arch.records[-1].energy_j:.1f} J")
    assert lines[-1].startswith("fig7 2/2: matching Q=2 ") and lines[-1].endswith(": done")
    # a cached case produces no progress line (its result line on stdout says it all)
    log2 = io.StringIO()
    assert S.run_study(st, tmp_path, rerun="off", progress_stream=log2) == 0
    assert log2.getvalue() == ""


def test_progress_bar_on_a_tty_redraws_one_line():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    s, out = Tty(), io.StringIO()
    p = Progress(
        {
            "fig3": [("id1", "matching Q=10"), ("id2", "matching Q=300")],
            "fig7": [("id1", "matching Q=10"), ("id3", "general Q=10")],
        },
        stream=s,
        out=out,
        width=200,
    )
    assert p.tty
    obs = ProgressObserver("id2", p.event)
    obs.on_start()
    obs.on_iterate(type("It", (), {"iteration": 14, "energy_j": 3401.25})())
    p.event(("done", "id1"))
    assert p.counts("fig3") == (1, 2) and p.counts("fig7") == (1, 2)  # a shared case
    p.result_line("[1/3] matching Q=10 id1 ok")
    p.close()
    text = s.getvalue()
    assert "\n" not in text[:-1] and text.count("\r") >= 3  # redrawn in place, newline at close
    last = text.rsplit("\r", 1)[-1]
    assert last.startswith("fig3 [###---] 1/2  fig7 [###---] 1/2  matching Q=300 it 14 E=3401.2 J")
    assert out.getvalue() == "[1/3] matching Q=10 id1 ok\n"


CONCURRENT = """
import sys
from pathlib import Path
from pipeline.run.synthetic import demo_study, install_fake_stage
from pipeline.run.sweep import run_study
if __name__ == "__main__":  # the Dask workers of jobs > 1 are spawned: they import this file
    install_fake_stage()
    name, jobs = sys.argv[2], int(sys.argv[3])
    sys.exit(run_study(demo_study(("matching",), (1.0, 2.0, 3.0), name=name), Path(sys.argv[1]),
                       jobs=jobs, rerun="off"))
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


def test_map_study_has_no_cases(tmp_path):
    st = study_from_dict({"kind": "map", "title": "deployment"}, "fig1", "fig1.toml")
    assert C.expand_study(st) == []
    assert S.run_studies([st], tmp_path, rerun="off") == 0
    assert not (tmp_path / "fig1").exists()  # nothing to archive
    with pytest.raises(
        ConfigError, match=r"fig1.toml: kind = 'map' has no cases; remove 'techniques'"
    ):
        study_from_dict({"kind": "map", "techniques": ["general"]}, "fig1", "fig1.toml")


def test_rate_case_cost_scales_with_positions_times_draws():
    small = study_from_dict({"kind": "rate", "rate": {"points": 5, "draws": 50}}, "f", "f.toml")
    full = study_from_dict({"kind": "rate"}, "f", "f.toml")  # 51 x 2000: ~13 s measured
    (c_small,), (c_full,) = C.expand_study(small), C.expand_study(full)
    assert S.estimated_cost_s(c_full) == pytest.approx(13.26)
    assert S.estimated_cost_s(c_small) == pytest.approx(13.26 * 250 / 102000)


def test_archive_of_other_code_is_recomputed_not_served(tmp_path, monkeypatch):
    """An archive whose code fingerprint differs from the running code is stale: the case is
    computed again (a cache keyed on inputs alone would serve old numbers after a solver
    change), while the case id, which diff matches on, stays the same."""
    from pipeline.run import runner
    from pipeline.store import archive as arch
    from pipeline.store import provenance

    study = _stale_study(tmp_path)
    (case,) = C.expand_study(study)[:1]
    out = tmp_path / "out"
    first = runner.run_case(case, out, log=lambda *a, **k: None)
    assert (first.outcome, first.obtained) == ("converged", "computed")
    assert runner.run_case(case, out, log=lambda *a, **k: None).obtained == "archived"
    monkeypatch.setattr(provenance, "_CODE_CACHE", ["0000000000000000"])  # "new code"
    again = runner.run_case(case, out, log=lambda *a, **k: None)
    assert again.obtained == "computed" and again.case_id == first.case_id
    assert (
        arch.read_verified(case.path(out))[0]["provenance"]["code_fingerprint"]
        == "0000000000000000"
    )


def _stale_study(tmp_path):
    import dataclasses

    from pipeline.study.schema import Scenario, SolverOptions, Study

    sc = dataclasses.replace(Scenario(), Delta_max=20.0, q_U=((10.0, 70.0),), q_I=((15.0, 75.0),))
    return Study(
        name="stale",
        techniques=("no_irs",),
        Q_mbit=(50.0,),
        scenario=sc,
        solver=SolverOptions(max_iterations=3),
    )


def test_an_archive_records_the_reference_values_of_its_model(tmp_path, fake_solver):
    """The provenance keeps V_e, V_me and P(0) of the model that computed the case, so the
    report shows an old archive's own values (docs/design.md section 3)."""
    study = demo_study(("general",), (1.0,))
    assert S.run_study(study, tmp_path, rerun="off") == 0
    model = A.read_archive(C.expand_study(study)[0].path(tmp_path)).provenance["model"]
    assert abs(model["V_e_mps"] - 18.30) < 0.01 and abs(model["V_me_mps"] - 10.21) < 0.01
    assert abs(model["P_hover_w"] - 168.49) < 0.01


def test_a_ctrl_c_that_a_c_extension_turns_into_an_exception_interrupts_the_run(
    tmp_path, fake_solver
):
    """Before: Clarabel turns a KeyboardInterrupt raised inside it into
    Exception('Invalid A update data'); with --jobs 1 the runner took it for a failed case
    and computed the next one.  A stage that does exactly that: the run is interrupted, the
    case is not recorded as failed, and no later case starts."""
    started = []

    def clarabel_like(technique, *a, **k):
        started.append(technique)
        for r in fake_stage(technique, *a, **k):
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)  # the handler runs here and raises KeyboardInterrupt
            except KeyboardInterrupt:
                raise Exception("Invalid A update data") from None
            yield r

    fake_solver(clarabel_like)
    assert S.run_study(demo_study(), tmp_path, rerun="off") == 130
    assert len(started) == 1
    log = json.loads((tmp_path / "demo" / "run.json").read_text(encoding="utf-8"))
    assert log["interrupted"] is True and log["cases"] == []
    assert not list((tmp_path / "demo").glob("*.mcap"))


def test_the_sigint_recorder_keeps_an_ignored_sigint_and_chains_a_handler():
    """A process started with SIGINT ignored (a background job) stays so while a case runs,
    and a caller's own SIGINT handler is still called (the recorder only notes the signal)."""
    prev = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with R._SigintSeen() as s:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
        assert not s.seen
        calls = []
        signal.signal(signal.SIGINT, lambda n, f: calls.append(n))
        with R._SigintSeen() as s:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
        assert s.seen and calls == [signal.SIGINT]
        assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # restored: the lambda
    finally:
        signal.signal(signal.SIGINT, prev)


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
