"""The Dask executor (pipeline/run/executor.py): a real scheduler and workers on 127.0.0.1, a
killed worker, a case that kills every worker it meets, Ctrl-C, and the client's checks of
what a worker sends.  The fake stage (pipeline/run/synthetic.py) stands in for the solvers: what is
tested is where cases run and what comes back, not the SCA."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.run import executor as X
from pipeline.run import runner as R
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.store import archive as A
from pipeline.study import cases as C

STUDY = """title = "executor test"
techniques = ["matching", "general"]
[sweep]
Q_mbit = [1, 2, 3]
"""

# the client as a user runs it, with the fake stage in place of the solvers (the workers get
# the client's stage with each case, so they solve with it too)
DRIVER = """
import signal, sys
from pipeline.run.synthetic import install_fake_stage
from pipeline.cli import main
if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)  # started in the background
    install_fake_stage()
    sys.exit(main(sys.argv[1:]))
"""


def _log(out: Path, name: str) -> dict:
    return json.loads((out / name / "run.json").read_text())


def _driver(tmp_path: Path) -> Path:
    p = tmp_path / "driver.py"
    p.write_text(DRIVER)
    return p


def _start_scheduler(tmp_path, env=None):
    """A ``dask scheduler`` on 127.0.0.1 (its own session); returns (Popen, address)."""
    sfile = tmp_path / "scheduler.json"
    proc = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "dask"),
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(sfile),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        for _ in range(300):
            if sfile.exists() and sfile.stat().st_size:
                break
            time.sleep(0.1)
        return proc, json.loads(sfile.read_text())["address"]
    except BaseException:  # no address: the test cannot use it, and it is stopped here
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes (one thread each) on
    127.0.0.1, stopped at the end.  Yields (address, worker Popens, env)."""
    env = dict(
        os.environ,
        PIPELINE_FAKE_SLEEP_S="0.25",
        PIPELINE_FAKE_ITERATIONS="6",
        DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=str(X.WORKER_LOSSES_ALLOWED),
    )
    bindir = Path(sys.executable).parent
    proc, address = _start_scheduler(tmp_path, env)
    procs = [proc]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        str(bindir / "dask"),
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                    cwd=tmp_path,
                )
            )
        from distributed import Client

        with Client(address, timeout=30, set_as_default=False) as c:
            c.wait_for_workers(2, timeout=60)
        yield address, procs[1:], env
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGKILL)  # its session: the worker under its nanny too
            except ProcessLookupError:
                pass
            p.wait(timeout=30)


def _kill_mid_case(address: str, run: subprocess.Popen, lines: list) -> str:
    """Wait until the client's progress shows a case at SCA iteration 2 (so its worker is
    computing it), SIGKILL that worker's process (not its nanny, which starts a new one);
    returns the case id.  ``lines`` collects the run's stderr."""
    import re
    import threading

    import psutil
    from distributed import Client

    threading.Thread(
        target=lambda: lines.extend(iter(run.stderr.readline, "")), daemon=True
    ).start()
    pattern = re.compile(r": \S+ Q=\S+ ([0-9a-f]{12}): it 2 E=")
    for _ in range(1200):
        hits = [m.group(1) for m in map(pattern.search, list(lines)) if m]
        if hits:
            break
        time.sleep(0.05)
    assert hits, "no case reached iteration 2: " + "".join(lines)
    cid = hits[0]
    with Client(address, timeout=30, set_as_default=False) as c:
        worker = next(w for w, keys in c.processing().items() if any(cid in str(k) for k in keys))
        pid = c.run(os.getpid, workers=[worker])[worker]
    psutil.Process(pid).kill()
    return cid


def test_scheduler_run_survives_a_killed_worker_and_matches_a_local_run(tmp_path, dask_cluster):
    """A study through --scheduler (a separately started scheduler and two workers): one
    worker is killed mid-case, every case still converges, the killed case was computed
    again (attempts >= 2 in run.json), the workers' progress reached the client's bar, and
    the archives diff clean (physical profile) against an embedded LocalCluster run."""
    address, _workers, env = dask_cluster
    study = tmp_path / "ex.toml"
    study.write_text(STUDY)
    driver = _driver(tmp_path)
    a, b = tmp_path / "a", tmp_path / "b"
    run = subprocess.Popen(
        [
            sys.executable,
            str(driver),
            "run",
            str(study),
            "--out",
            str(a),
            "--scheduler",
            address,
            "--rerun",
            "save",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    lines: list = []
    killed = _kill_mid_case(address, run, lines)
    out = run.stdout.read()
    run.wait(timeout=300)
    err = "".join(lines)
    assert run.returncode == 0, out + err
    log = _log(a, "ex")
    assert log["complete"] and log["all_converged"] and len(log["cases"]) == 6
    by_id = {c["case_id"]: c for c in log["cases"]}
    assert by_id[killed]["attempts"] >= 2, by_id[killed]
    assert all(
        c["obtained"] == "computed" and c["worker"].startswith("tcp://127.0.0.1")
        for c in log["cases"]
    )
    assert " it 3 E=" in err  # iteration events from the workers, through the scheduler
    for f in sorted((a / "ex").glob("*.mcap")):
        A.read_archive(f)  # written by the client, verified
        assert f.with_suffix(".rrd").is_file()  # rebuilt by the client from the archive
    assert not list(a.rglob("*.partial"))
    local = subprocess.run(
        [
            sys.executable,
            str(driver),
            "run",
            str(study),
            "--out",
            str(b),
            "--jobs",
            "2",
            "--rerun",
            "off",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert local.returncode == 0, local.stdout + local.stderr
    diff = subprocess.run(
        [sys.executable, "-m", "pipeline", "diff", str(a / "ex"), str(b / "ex")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert diff.returncode == 0, diff.stdout + diff.stderr
    assert "DIFF" not in diff.stdout


def test_a_ctrl_c_while_a_case_is_archived_keeps_that_case(tmp_path, fake_solver, monkeypatch):
    """Before (a hostile tester's report): a Ctrl-C in the ~0.2 s while the client verified
    and wrote a finished case's archive interrupted the write, and the case was lost although
    its result had been shown.  Here the Ctrl-C comes at the start of the first install: that
    case is archived, then the run stops (exit 130)."""
    real, calls = X._install, []

    def install_under_ctrl_c(case, *a, **k):
        calls.append(case.case_id)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)  # the handler runs here: noted, not raised
        return real(case, *a, **k)

    monkeypatch.setattr(X, "_install", install_under_ctrl_c)
    study = demo_study(("matching",), (1.0, 2.0, 3.0, 4.0))
    assert S.run_study(study, tmp_path, jobs=2, rerun="off") == 130
    archived = {C.id_from_filename(f) for f in (tmp_path / "demo").glob("*.mcap")}
    assert calls[0] in archived
    log = _log(tmp_path, "demo")
    assert log["interrupted"] and calls[0] in {c["case_id"] for c in log["cases"]}


def test_the_deferred_ctrl_c_keeps_an_ignored_sigint_ignored():
    prev = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with R.sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # nothing raised either
    finally:
        signal.signal(signal.SIGINT, prev)


def test_a_case_that_kills_every_worker_fails_with_that_reason(
    tmp_path, fake_solver, monkeypatch, capsys
):
    """The case at Q = 2 kills its worker process each time (as an out-of-memory kill
    would): after WORKER_LOSSES_ALLOWED retries it is recorded failed, naming the reason,
    and every other case converges."""
    monkeypatch.setenv("PIPELINE_FAKE_KILL_Q", "2")
    study = demo_study(("matching",), (1.0, 2.0, 3.0))
    assert S.run_study(study, tmp_path, jobs=2, rerun="off") == 1
    log = _log(tmp_path, "demo")
    assert log["complete"] and len(log["cases"]) == 3
    by_q = {c["Q_mbit"]: c for c in log["cases"]}
    assert by_q[2.0]["outcome"] == "failed"
    assert f"died {X.WORKER_LOSSES_ALLOWED + 1} times" in by_q[2.0]["message"]
    assert by_q[2.0]["attempts"] == X.WORKER_LOSSES_ALLOWED + 1
    assert by_q[1.0]["outcome"] == by_q[3.0]["outcome"] == "converged"
    assert "FAILED" in capsys.readouterr().err


def _start_jobs_2(tmp_path, sleep_s: float, iterations: int):
    """``run ex.toml --jobs 2`` of the fake stage in its own session (as a terminal's
    foreground job: SIGINT reaches its process group), with its own TMPDIR; returns
    (Popen, out, tmp)."""
    study = tmp_path / "ex.toml"
    study.write_text(STUDY)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(
        os.environ,
        PIPELINE_FAKE_SLEEP_S=str(sleep_s),
        PIPELINE_FAKE_ITERATIONS=str(iterations),
        TMPDIR=str(tmp),
    )
    out = tmp_path / "out"
    p = subprocess.Popen(
        [
            sys.executable,
            str(_driver(tmp_path)),
            "run",
            str(study),
            "--out",
            str(out),
            "--jobs",
            "2",
            "--rerun",
            "off",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    return p, out, tmp


def _ctrl_c(p) -> tuple[str, str]:
    """SIGINT to the process group of ``p`` (Ctrl-C in a terminal), then its output; it must
    exit 130 (killed if it does not end within 60 s)."""
    try:
        os.killpg(p.pid, signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, stdout + stderr
    return stdout, stderr


def test_ctrl_c_cancels_and_run_json_lists_every_finished_case(tmp_path):
    """SIGINT to the run's process group (as Ctrl-C in a terminal) while cases run on the
    embedded cluster: exit 130, no worker process left, run.json lists exactly the cases
    whose archives are complete, and the killed workers' case folders are gone from the
    temporary directory with the cluster's scratch.  (How fast it stops is measured, not
    asserted: see the README, Executor.)"""
    p, out, tmp = _start_jobs_2(tmp_path, sleep_s=0.4, iterations=6)
    import psutil

    try:
        for _ in range(1200):  # until the first two cases are archived and two more run
            if len(list((out / "ex").glob("*.mcap"))) >= 2:
                break
            time.sleep(0.05)
        time.sleep(0.5)
        children = psutil.Process(p.pid).children(recursive=True)
    finally:
        stdout, stderr = _ctrl_c(p)
    log = _log(out, "ex")
    assert log["interrupted"] and not log["complete"]
    archived = {C.id_from_filename(f) for f in (out / "ex").glob("*.mcap")}
    assert {c["case_id"] for c in log["cases"]} == archived and 2 <= len(archived) < 6
    # the last line says what is on the disk (before: "the current one is left as .partial",
    # a file that the embedded cluster's client never writes)
    (line,) = [ln for ln in stderr.splitlines() if ln.startswith("interrupted:")]
    assert f"{len(archived)} of 6 case(s) archived, {6 - len(archived)} without an outcome" in line
    named = line.split("left as .partial: ")[1:]
    assert all(Path(p).exists() for p in ", ".join(named).replace(" ...", "").split(", ") if p)
    assert bool(named) == bool(list((out / "ex").glob("*.partial")))
    psutil.wait_procs(children, timeout=10)
    assert not [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    assert list(tmp.iterdir()) == []


def test_ctrl_c_while_the_embedded_cluster_starts_is_not_lost(tmp_path):
    """Before: SIGINT was ignored in the client while the LocalCluster's workers started
    (so that they would inherit the ignoring), and a Ctrl-C in those 1-2 s was lost: the run
    went on to the end.  It is held and acted on once the cluster is up: exit 130, nothing
    computed, no worker left, the private scratch folder removed."""
    import psutil

    p, out, tmp = _start_jobs_2(tmp_path, sleep_s=0.2, iterations=3)
    try:
        seen = []
        for _ in range(1200):  # until the first worker process is being spawned
            try:
                seen = [
                    c
                    for c in psutil.Process(p.pid).children(recursive=True)
                    if "spawn_main" in " ".join(c.cmdline())
                ]
            except psutil.Error:
                pass
            if seen or p.poll() is not None:
                break
            time.sleep(0.01)
    finally:
        stdout, stderr = _ctrl_c(p)
    assert seen, "no worker process was started"
    assert "Traceback" not in stderr, stderr
    assert not list((out / "ex").glob("*.mcap"))
    assert _log(out, "ex")["interrupted"] is True
    psutil.wait_procs(seen, timeout=10)
    assert not [c for c in seen if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    assert list(tmp.iterdir()) == []


def test_the_client_refuses_an_archive_that_is_not_the_case(tmp_path, fake_solver):
    """What a worker sends is verified as the file it will be before anything is written: a
    flipped byte, or the archive of another case, fails the case and writes nothing."""
    study = demo_study(("matching",), (1.0, 2.0))
    c1, c2 = C.expand_study(study)
    from pipeline.run.runner import stage_fingerprint

    fp = stage_fingerprint(fake_solver())
    got1 = X.compute_on_worker(c1, fake_solver(), "off", None, "t", fp)
    got2 = X.compute_on_worker(c2, fake_solver(), "off", None, "t", fp)
    assert got1["outcome"]["outcome"] == "converged" and got1["archive"]
    ok = X._install(c1, got1, tmp_path, False, 1, fp)
    # an archive of another stage (or other code) than the client's is refused
    other = X._install(c1, got1, tmp_path / "o", False, 1, "0" * 16)
    assert other.outcome == "failed" and "runs other pipeline code" in other.message
    assert ok.outcome == "converged" and A.read_archive(c1.path(tmp_path)).result.converged
    bad = bytearray(got2["archive"])
    bad[len(bad) // 2] ^= 0x01
    o = X._install(c2, dict(got2, archive=bytes(bad)), tmp_path, False, 1, fp)
    assert o.outcome == "failed" and "failed verification" in o.message
    o = X._install(c2, dict(got2, archive=got1["archive"]), tmp_path, False, 1, fp)
    assert o.outcome == "failed" and "case id mismatch" in o.message
    assert not c2.path(tmp_path).exists()


@pytest.mark.parametrize(
    "bad,needle",
    [
        ("8786", "tcp://HOST:PORT"),
        ("http://h:8786", "tcp://HOST:PORT"),
        ("tcp://h:8786/x", "tcp://HOST:PORT"),
        ("tcp:// h:1", "tcp://HOST:PORT"),
        # refused at once, not after a 10-20 s timeout
        ("tls://127.0.0.1:8786", "tls:// is not supported"),
        ("tcp://127.0.0.1:0", "port 0 is not allowed; expected 1 to 65535"),
        ("127.0.0.1:99999", "port 99999 is not allowed; expected 1 to 65535"),
        # a traceback after 20 s before (Dask's "missing port number"), and a 10 s timeout
        ("tcp://127.0.0.1", "tcp://HOST:PORT"),
        ("tcp://u@127.0.0.1:8786", "tcp://HOST:PORT"),
    ],
)
def test_a_bad_scheduler_address_is_one_line_exit_2(tmp_path, bad, needle, capsys):
    from pipeline.cli import main

    assert main(["run", "fig7", "--out", str(tmp_path / "o"), "--scheduler", bad]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scheduler" in err and needle in err
    assert not (tmp_path / "o").exists()


def test_scheduler_and_jobs_exclude_each_other_and_env_is_read(tmp_path, monkeypatch, capsys):
    from pipeline.cli import main

    monkeypatch.setenv(X.SCHEDULER_ENV, "nonsense")
    assert main(["run", "fig7", "--out", str(tmp_path / "o")]) == 2
    assert "$PIPELINE_SCHEDULER" in capsys.readouterr().err
    monkeypatch.setenv(X.SCHEDULER_ENV, "tcp://127.0.0.1:8786")
    assert main(["run", "fig7", "--out", str(tmp_path / "o"), "--jobs", "2"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_no_scheduler_there_is_exit_1_and_nothing_written(tmp_path, monkeypatch, capsys):
    import socket

    from pipeline.cli import main

    monkeypatch.setattr(X, "CONNECT_TIMEOUT_S", 2.0)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(
        ["run", "fig7", "--out", str(tmp_path / "o"), "--scheduler", f"tcp://127.0.0.1:{port}"]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "cannot connect to the Dask scheduler" in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "fig7").exists()


def test_the_client_rebuilt_rrd_shows_what_the_live_view_showed(tmp_path, fake_solver):
    """--rerun save on a worker: the client rebuilds NAME.rrd from the archive alone; it
    holds the same entities at the same SCA iterations as the live recording of the case."""
    import shutil

    from pipeline.run.live import LiveSession, rebuild_rrd, rrd_summary
    from pipeline.run.runner import run_case

    (case,) = C.expand_study(demo_study(("matching",), (2.0,)))
    assert run_case(case, tmp_path / "live", live=LiveSession("save")).ok
    live = case.path(tmp_path / "live")
    there = case.path(tmp_path / "rebuilt")
    there.parent.mkdir(parents=True)
    shutil.copy(live, there)
    assert rebuild_rrd(there, tmp_path / "rebuilt") == there.with_suffix(".rrd")
    assert rrd_summary(there.with_suffix(".rrd")) == rrd_summary(live.with_suffix(".rrd"))


def test_a_local_cluster_leaves_nothing_in_the_temporary_directory(tmp_path):
    """Before: --jobs 2 left $TMPDIR/dask-scratch-space/{global,purge}.lock behind,
    outside --out; the embedded cluster's scratch is a private folder removed at the end."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline",
            "run",
            str(root / "tests" / "reference" / "study.toml"),
            "--out",
            str(tmp_path / "out"),
            "--jobs",
            "2",
            "--rerun",
            "off",
        ],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=600,
        env=dict(os.environ, TMPDIR=str(tmp)),
    )
    assert r.returncode == 0, r.stderr[-1500:]
    assert list(tmp.iterdir()) == []


def test_a_listener_that_is_not_a_dask_scheduler_is_one_line_not_a_hang(
    tmp_path, capsys, monkeypatch
):
    """Before: a live non-Dask listener (here a socket that accepts and never
    answers) hung forever: the connect timeout did not cover the handshake.  The whole
    connection is bounded: one line, exit 1."""
    import socket

    from pipeline.cli import main

    monkeypatch.setattr(X, "CONNECT_TIMEOUT_S", 1.0)
    monkeypatch.setattr(X, "HANDSHAKE_GRACE_S", 1.0)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        rc = main(
            [
                "run",
                "tests/reference/study.toml",
                "--out",
                str(tmp_path / "o"),
                "--scheduler",
                f"tcp://127.0.0.1:{port}",
                "--rerun",
                "off",
            ]
        )
        assert time.monotonic() - t0 < 30
    finally:
        srv.close()
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"tcp://127.0.0.1:{port}" in err[0]


def test_a_scheduler_without_workers_is_waited_for_then_one_line(tmp_path):
    """Before: a scheduler with no worker waited forever and printed "1 worker
    threads now".  run says it waits, and gives up after --wait-workers: one line, exit 1,
    nothing written under --out."""
    proc, address = _start_scheduler(tmp_path)
    try:
        root = Path(__file__).resolve().parent.parent
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline",
                "run",
                str(root / "tests" / "reference" / "study.toml"),
                "--out",
                str(tmp_path / "out"),
                "--scheduler",
                address,
                "--wait-workers",
                "2",
                "--rerun",
                "off",
            ],
            capture_output=True,
            text=True,
            cwd=root,
            timeout=120,
        )
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()
    assert err[0].startswith(f"the Dask scheduler {address} has no worker yet: waiting up to 2 s")
    assert len(err) == 2 and "has no worker after 2 s (--wait-workers)" in err[1]
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.mcap"))


def test_wait_workers_needs_a_scheduler_and_a_sane_value(tmp_path, capsys):
    from pipeline.cli import main

    for args, needle in (
        (["--wait-workers", "5"], "--wait-workers needs --scheduler"),
        (
            ["--scheduler", "tcp://127.0.0.1:8786", "--wait-workers", "-1"],
            "--wait-workers -1: expected seconds from 0 to 1e7",
        ),
    ):
        assert main(["run", "fig7", "--out", str(tmp_path / "o"), *args]) == 2
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_harmless_sync_cancel_error_of_distributed_is_not_printed():
    """A second hostile pass: a Ctrl-C while the client waited in distributed's sync()
    printed tornado's 'Exception in callback ... sync.<locals>.cancel' traceback (a NameError
    inside distributed/utils.py that cancels nothing).  That record is dropped; any other
    error is still logged."""
    import logging
    import sys

    ns: dict = {}
    exec(compile("def cancel():\n    return future\n", "/site/distributed/utils.py", "exec"), ns)
    other: dict = {}
    exec(compile("def cancel():\n    return future\n", "/site/mine.py", "exec"), other)

    def record(fn):
        try:
            fn()
        except NameError:
            return logging.LogRecord(
                "tornado.application",
                logging.ERROR,
                "",
                0,
                "Exception in callback",
                None,
                sys.exc_info(),
            )

    f = X._SyncCancelBug()
    assert not f.filter(record(ns["cancel"])) and f.filter(record(other["cancel"]))
    X._quiet_sync_cancel_bug()
    X._quiet_sync_cancel_bug()
    filters = logging.getLogger("tornado.application").filters
    assert sum(isinstance(x, X._SyncCancelBug) for x in filters) == 1
