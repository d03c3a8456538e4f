"""Runner: case expansion and ids, skip/force, failures, and a real SIGKILL mid-run."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from pipeline.run import runner as R
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.store import archive as A
from pipeline.study import cases as C
from pipeline.study.assemble import study_from_dict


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
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.run.sweep import run_study
sys.exit(run_study(demo_study(("matching",), (1.0, 2.0, 3.0)), Path(sys.argv[1]), rerun="off",
                   stage=fake_stage))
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


def test_an_interrupted_forced_run_counts_only_its_own_archives(tmp_path):
    """With --force an older archive on the disk is not this run's: the last line of an
    interrupted run counts the cases it finished, so archived + left add up to all."""
    from types import SimpleNamespace

    from pipeline.run.sweep import _interrupted_line

    def work(cid):
        p = tmp_path / f"c_{cid}.mcap"
        p.write_bytes(b"old")  # every case has an archive of an earlier run
        return SimpleNamespace(case=SimpleNamespace(case_id=cid, path=lambda out, p=p: p))

    w = [work(c) for c in ("a", "b", "c")]
    results = {("s", "a"): object()}  # this run finished case a only
    assert _interrupted_line(w, results, tmp_path, force=True).startswith(
        "interrupted: 1 of 3 case(s) archived, 2 without an outcome"
    )
    assert _interrupted_line(w, results, tmp_path).startswith("interrupted: 3 of 3 case(s)")
