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

from pipeline import archive as A
from pipeline import runner as R
from pipeline import solvers
from pipeline.config import ConfigError, study_from_dict
from pipeline.testing import demo_study, fake_stage


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(solvers, "stage", fake_stage)
    for t in ("general", "matching", "no_irs", "low_complexity"):
        monkeypatch.setitem(R._STAGE_MODULES, t, "pipeline.testing")


def test_cases_are_techniques_times_sweep_with_content_ids():
    st = demo_study(("matching", "general"), (1.0, 2.5, 4.0))
    cases = R.expand_study(st)
    assert [(c.technique, c.Q_mbit) for c in cases] == [
        ("matching", 1.0), ("matching", 2.5), ("matching", 4.0),
        ("general", 1.0), ("general", 2.5), ("general", 4.0)]
    assert np.array_equal(cases[1].Q_vector, [2.5, 2.5, 2.5])  # same Q for all K UEs
    ids = [c.case_id for c in cases]
    assert len(set(ids)) == 6 and all(len(i) == 12 for i in ids)
    assert cases[1].filename == f"matching_Q2.5_{ids[1]}.mcap"
    # stable: same inputs, same id, whatever the study is called or which other cases it has
    again = R.expand_study(demo_study(("general",), (2.5,), name="other"))
    assert again[0].case_id == cases[4].case_id
    # anything that determines the result changes the id
    changed = study_from_dict({"techniques": ["general"], "sweep": {"Q_mbit": [2.5]},
                               "scenario": {"P_c": 0.05}}, "x", "x.toml")
    assert R.expand_study(changed)[0].case_id != cases[4].case_id
    solver = study_from_dict({"techniques": ["general"], "sweep": {"Q_mbit": [2.5]},
                              "solver": {"epsilon": 1e-5}}, "x", "x.toml")
    assert R.expand_study(solver)[0].case_id != cases[4].case_id


def test_run_skip_and_force(tmp_path, fake, capsys):
    st = demo_study()
    assert R.run_study(st, tmp_path, rerun="off") == 0
    files = sorted((tmp_path / "demo").glob("*.mcap"))
    assert len(files) == 4 and not list((tmp_path / "demo").glob("*.partial"))
    arch = A.read_archive(files[0])
    assert arch.case["study"] == "demo" and len(arch.records) == 7 and arch.result.converged
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    assert R.run_study(st, tmp_path, rerun="off") == 0
    assert {p: p.stat().st_mtime_ns for p in files} == mtimes  # finished cases skipped
    assert capsys.readouterr().out.count("skipped") == 4
    time.sleep(0.01)
    assert R.run_study(st, tmp_path, force=True, rerun="off") == 0
    assert all(p.stat().st_mtime_ns != mtimes[p] for p in files)
    log = json.loads((tmp_path / "demo" / "run.json").read_text())
    assert [c["status"] for c in log["cases"]] == ["ok"] * 4


def test_a_failing_case_does_not_stop_the_sweep(tmp_path, fake, monkeypatch, capsys):
    monkeypatch.setenv("PIPELINE_FAKE_FAIL_Q", "1.0")
    st = demo_study(("matching",), (1.0, 2.5))
    assert R.run_study(st, tmp_path, rerun="off") == 1
    folder = tmp_path / "demo"
    assert len(list(folder.glob("matching_Q2.5_*.mcap"))) == 1
    assert len(list(folder.glob("matching_Q1_*.mcap.partial"))) == 1
    log = json.loads((folder / "run.json").read_text())
    assert [c["status"] for c in log["cases"]] == ["failed", "ok"]
    assert "synthetic numerical failure" in log["cases"][0]["message"]
    assert "FAILED matching Q=1" in capsys.readouterr().err
    monkeypatch.delenv("PIPELINE_FAKE_FAIL_Q")
    assert R.run_study(st, tmp_path, rerun="off") == 0  # redoes only the failed case
    assert not list(folder.glob("*.partial"))


def test_infeasible_result_is_archived_but_fails_the_exit_code(tmp_path, monkeypatch):
    import dataclasses

    def infeasible(*a, **k):
        for r in fake_stage(*a, **k):
            yield dataclasses.replace(r, feasible=False, status="infeasible") if isinstance(r, A.Result) else r
    monkeypatch.setattr(solvers, "stage", infeasible)
    monkeypatch.setitem(R._STAGE_MODULES, "general", "pipeline.testing")
    st = demo_study(("general",), (3.0,))
    assert R.run_study(st, tmp_path, rerun="off") == 1
    assert len(list((tmp_path / "demo").glob("*.mcap"))) == 1
    assert R.run_study(st, tmp_path, rerun="off") == 1  # still reported when skipped


def test_unbuilt_technique_is_an_error_before_anything_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(R._STAGE_MODULES, "no_irs", "pipeline.solvers.not_built_yet")
    st = demo_study(("no_irs",), (1.0,))
    assert R.run_study(st, tmp_path, rerun="off") == 2
    assert "technique 'no_irs' is not built yet" in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()
    with pytest.raises(ConfigError, match="not built yet"):
        R.check_techniques_built(st)


DRIVER = """
import sys
from pathlib import Path
from pipeline.testing import demo_study, install_fake_stage
from pipeline.runner import run_study
install_fake_stage()
sys.exit(run_study(demo_study(("matching",), (1.0, 2.0, 3.0)), Path(sys.argv[1]), rerun="off"))
"""


def _start_driver(tmp_path, sleep_s):
    env = dict(os.environ, PIPELINE_FAKE_SLEEP_S=str(sleep_s), PIPELINE_FAKE_ITERATIONS="8")
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    return subprocess.Popen([sys.executable, str(script), str(tmp_path / "out")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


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
def test_killed_run_keeps_finished_cases_and_redoes_only_the_partial(tmp_path, sig, fake):
    folder = tmp_path / "out" / "demo"
    proc = _start_driver(tmp_path, sleep_s=0.1)
    # kill once case 1 is finished and case 2 has written a few iterations
    def ready():
        parts = list(folder.glob("matching_Q2_*.mcap.partial"))
        return len(list(folder.glob("matching_Q1_*.mcap"))) == 1 and parts and parts[0].stat().st_size > 3000
    _wait_for(ready, proc)
    proc.send_signal(sig)
    rc = proc.wait(timeout=30)
    assert rc == (-signal.SIGKILL if sig == signal.SIGKILL else 130)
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
    assert R.run_study(demo_study(("matching",), (1.0, 2.0, 3.0)), tmp_path / "out", rerun="off") == 0
    assert done[0].stat().st_mtime_ns == mtime
    assert len(list(folder.glob("*.mcap"))) == 3 and not list(folder.glob("*.partial"))
    log = json.loads((folder / "run.json").read_text())
    assert [c["status"] for c in log["cases"]] == ["skipped", "ok", "ok"]


def test_list_studies(tmp_path, fake, monkeypatch, capsys):
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "demo.toml").write_text('techniques = ["matching", "general"]\n[sweep]\nQ_mbit = [1.0, 2.5]\n')
    (studies / "bad.toml").write_text('techniques = ["nope"]\n')
    import pipeline.config as C
    monkeypatch.setattr(C, "STUDIES_DIR", studies)
    out = tmp_path / "out"
    R.run_study(demo_study(("matching",), (1.0,)), out, rerun="off")
    assert R.list_studies(out) == 2  # the bad study file is reported
    cap = capsys.readouterr()
    row = [l for l in cap.out.splitlines() if l.startswith("demo")][0].split()
    assert row[:5] == ["demo", "sca", "4", "1", "0"]
    assert "unknown technique 'nope'" in cap.err


def test_rate_study_is_one_archive_on_the_rate_channel(tmp_path):
    st = study_from_dict({"kind": "rate", "scenario": {"q_U": [[250.0, 0.0]], "q_I": [[245.0, 0.0]]},
                          "rate": {"points": 5, "draws": 50}}, "fig2", "fig2.toml")
    assert R.run_study(st, tmp_path, rerun="off") == 0
    (p,) = list((tmp_path / "fig2").glob("rate_curve_*.mcap"))
    arch = A.read_archive(p)
    assert arch.case["kind"] == "rate" and arch.result is None
    assert list(arch.rate_curve["uav_x_m"]) == [0.0, 125.0, 250.0, 375.0, 500.0]
    assert (arch.rate_curve["closed_form_mbps"] > 0).all() and arch.rate_info["draws"] == 50
