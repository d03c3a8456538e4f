"""``run --cluster slurm`` (pipeline/run/executor.py, ``open_jobqueue``): its usage errors,
and a real run on a single-node Slurm started by tests/slurm/single-node.sh, with one of its
worker jobs cancelled mid-case.

The Slurm test skips (saying why) where the script cannot get a Slurm: not root, no
apt-get, an install that failed.  It leaves the Slurm daemons running (the script is
idempotent and the next run reuses them) and cancels every job it started: they carry a job
name of their own, and only jobs of that name are ever cancelled.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipeline.run import executor as X

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tests" / "slurm" / "single-node.sh"

STUDY = """title = "slurm test"
techniques = ["matching", "general"]
[sweep]
Q_mbit = [1, 2, 3]
"""

# the client as a user runs it (pipeline.cli.main), with the fake stage in place of the
# solvers: cases of a known length (the workers get the client's stage with each case)
DRIVER = """
import signal, sys
from pipeline.run.synthetic import install_fake_stage
from pipeline.cli import main
if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)  # started in the background
    install_fake_stage()
    sys.exit(main(sys.argv[1:]))
"""

#: the fake stage's cases: 8 iterations of 0.5 s, a case 4 s: 6 cases on 2 jobs take long
#: enough for a job to be cancelled in the middle of one, and the run stays well under a
#: minute
FAKE_ENV = {"PIPELINE_FAKE_SLEEP_S": "0.5", "PIPELINE_FAKE_ITERATIONS": "8"}


# ---------------------------------------------------------------------------- usage errors


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--cluster-option", "memory=2GiB"], "--cluster-option needs --cluster"),
        (["--cluster-jobs", "3"], "--cluster-jobs needs --cluster"),
        (["--cluster", "slurm", "--cluster-jobs", "0"], "--cluster-jobs 0: expected an integer"),
        (["--cluster", "slurm", "--jobs", "2"], "--jobs 2 and --cluster slurm exclude each other"),
        (
            ["--cluster", "slurm", "--scheduler", "tcp://127.0.0.1:8786"],
            "--scheduler tcp://127.0.0.1:8786 and --cluster slurm exclude each other",
        ),
        (["--cluster", "slurm", "--cluster-option", "memory"], "'memory': expected KEY=VALUE"),
        (["--cluster", "slurm", "--cluster-option", "=4GiB"], "expected KEY=VALUE"),
        (
            ["--cluster", "slurm", "--cluster-option", "colour=blue"],
            "'colour' is not a keyword of dask-jobqueue's SLURMCluster jobs; expected one of",
        ),
        (
            ["--cluster", "slurm", "--cluster-option", "security=x"],
            "'security' is not a keyword",
        ),
        (
            ["--cluster", "slurm", "--cluster-option", "queue=a", "--cluster-option", "queue=b"],
            "queue is given twice",
        ),
        (
            ["--cluster", "slurm", "--cluster-option", "memory=lots"],
            "--cluster-option memory=lots: expected a positive size",
        ),
        (
            ["--cluster", "slurm", "--cluster-option", "interface=nosuchif0"],
            "interface=nosuchif0: no such network interface here; expected one of",
        ),
        (["--cluster", "lsf"], "argument --cluster: invalid choice: 'lsf'"),
        (["--cluster", "slurm", "--cluster-option", "processes=0"], "expected an integer >= 1"),
        (["--cluster", "slurm", "--cluster-option", "cores=-2"], "expected an integer >= 1"),
        (["--cluster", "slurm", "--cluster-option", "protocol=tls://"], "not a keyword"),
        (["--cluster", "slurm", "--cluster-option", "memory=0"], "expected a positive size"),
        (["--cluster", "slurm", "--cluster-option", "nanny=maybe"], "expected true or false"),
        (["--cluster", "slurm", "--cluster-option", "death_timeout=x"], "expected a number"),
    ],
)
def test_a_bad_cluster_flag_is_one_line_exit_2_and_nothing_written(tmp_path, args, needle, capsys):
    from pipeline.cli import main

    out = tmp_path / "o"
    assert main(["run", "fig7", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and needle in err, err
    assert not out.exists()


def test_without_dask_jobqueue_cluster_says_what_to_install(tmp_path, monkeypatch, capsys):
    from pipeline.cli import main

    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)  # import fails as if missing
    out = tmp_path / "o"
    assert main(["run", "fig7", "--out", str(out), "--cluster", "slurm"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install dask-jobqueue" in err, err
    assert not out.exists()


def test_cluster_options_follow_the_job_class_signature():
    """The keys are the Job class's keywords (from its signature, not a hand list); list
    keys repeated build a list; numbers and booleans are typed; the pipeline's own keywords
    and the deprecated names are refused."""
    keys = X.jobqueue_keys("slurm")
    assert {"memory", "walltime", "queue", "account", "job_extra_directives"} <= set(keys)
    assert {"interface", "log_directory", "local_directory", "job_name"} <= set(keys)
    assert not {"scheduler", "name", "security", "job_extra", "env_extra"} & set(keys)
    got = X.jobqueue_options(
        "slurm",
        [
            "job_extra_directives=--cpus-per-task=1",
            "job_extra_directives=--exclusive",
            "walltime=04:00:00",
            "cores=2",
            "nanny=false",
            "memory=2GiB",
        ],
    )
    assert got == {
        "job_extra_directives": ["--cpus-per-task=1", "--exclusive"],
        "walltime": "04:00:00",
        "cores": 2,
        "nanny": False,
        "memory": "2GiB",
    }
    assert {"cores", "processes", "memory", "job_name"} <= set(X.JOB_DEFAULTS)
    # typed by the key, not by the look: an account or partition of digits stays a string
    assert X.jobqueue_options("slurm", ["account=00123", "queue=007", "nanny=no"]) == {
        "account": "00123",
        "queue": "007",
        "nanny": False,
    }
    # SGE's project is its qsub -P; only Slurm's deprecated alias of account is refused
    assert X.jobqueue_options("sge", ["project=x"]) == {"project": "x"}


def test_an_invalid_scheduler_variable_does_not_stop_cluster(tmp_path, monkeypatch, capsys):
    """$PIPELINE_SCHEDULER is a default that --cluster overrides: it is not read then."""
    from pipeline.cli import main

    monkeypatch.setenv(X.SCHEDULER_ENV, "tls://x:1")
    out = tmp_path / "o"
    args = ["run", "fig7", "--out", str(out), "--cluster", "slurm"]
    assert main(args + ["--cluster-option", "colour=blue"]) == 2
    assert "colour" in capsys.readouterr().err  # the option's error, not the variable's


def test_importing_dask_jobqueue_keeps_ctrl_c_a_keyboard_interrupt():
    """dask_jobqueue's runner module sets a SIGINT handler that calls sys.exit() when it is
    imported (a Ctrl-C would end a run with exit 0 instead of cancelling it, exit 130); the
    executor puts the one before back.  In a fresh interpreter, where it is not imported
    yet."""
    code = (
        "import signal\n"
        "from pipeline.run import executor as X\n"
        "before = signal.getsignal(signal.SIGINT)\n"
        "X.jobqueue_keys('slurm')\n"
        "import dask_jobqueue\n"
        "assert signal.getsignal(signal.SIGINT) is before, signal.getsignal(signal.SIGINT)\n"
        "print('kept')\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "kept", p.stdout + p.stderr


def test_wait_workers_is_taken_with_cluster(tmp_path, capsys):
    """--wait-workers with --cluster passes the usage checks (a bad value still does not)."""
    from pipeline.cli import main

    out = tmp_path / "o"
    args = ["run", "fig7", "--out", str(out), "--cluster", "slurm", "--wait-workers", "-1"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--wait-workers -1: expected seconds" in err and "needs --scheduler" not in err
    assert not out.exists()


# ---------------------------------------------------------------------------- a real Slurm


@pytest.fixture(scope="module")
def slurm():
    """A single-node Slurm from tests/slurm/single-node.sh, or a skip that says why."""
    if os.geteuid() != 0:
        pytest.skip("a single-node Slurm needs root (tests/slurm/single-node.sh)")
    if shutil.which("sbatch") is None and shutil.which("apt-get") is None:
        pytest.skip("no Slurm here and no apt-get to install one")
    try:
        p = subprocess.run(
            ["bash", str(SCRIPT)], capture_output=True, text=True, timeout=600, stdin=None
        )
    except subprocess.TimeoutExpired:
        pytest.skip("tests/slurm/single-node.sh did not finish within 600 s")
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or ["no message"])[-1]
        pytest.skip(f"no single-node Slurm: {why}")
    # jobs go only to the script's own Slurm, never to a real cluster's configuration
    marker = re.search(r'^MARKER="(.+)"$', SCRIPT.read_text(), re.M).group(1)
    conf = Path("/etc/slurm/slurm.conf")
    first = conf.read_text().split("\n", 1)[0] if conf.is_file() else ""
    if first != marker:
        pytest.skip(f"{conf} has no marker line of tests/slurm/single-node.sh: not its Slurm")
    if os.environ.get("SLURM_CONF", str(conf)) != str(conf):
        pytest.skip(f"SLURM_CONF={os.environ['SLURM_CONF']}: not tests/slurm/single-node.sh's")
    assert "single-node Slurm up" in p.stdout


def _squeue(name: str) -> list[str]:
    """Ids of the jobs named ``name`` that Slurm still has (pending, running, ending)."""
    p = subprocess.run(
        ["squeue", "--noheader", "--name", name, "--format", "%i"],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return p.stdout.split()


def _left_after_completing(name: str, tries: int = 60) -> list[str]:
    """The jobs named ``name`` still in Slurm once those completing (state CG, a cancelled
    job's processes being stopped) are through, waiting up to ``tries`` s."""
    for _ in range(tries):
        left = _squeue(name)
        if not left:
            return []
        time.sleep(1)
    return left


def _job_state(job: str) -> str:
    """Slurm's state of a job that ended a moment ago (kept for MinJobAge, 300 s)."""
    p = subprocess.run(
        ["scontrol", "-o", "show", "job", job], capture_output=True, text=True, timeout=30
    )
    m = re.search(r"JobState=(\S+)", p.stdout)
    return m.group(1) if m else p.stderr.strip()


def _start_run(tmp_path, name: str, out: Path, jobs: int, fake: dict) -> subprocess.Popen:
    """The driver's ``run --cluster slurm`` of :data:`STUDY` into ``out`` in the background,
    in its own session, stdout and stderr to files of tmp_path."""
    study = tmp_path / "ex.toml"
    study.write_text(STUDY)
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    cwd = tmp_path / "cwd"
    cwd.mkdir(exist_ok=True)
    args = [sys.executable, str(driver), "run", str(study), "--out", str(out)]
    args += ["--cluster", "slurm", "--cluster-jobs", str(jobs), "--rerun", "off"]
    args += ["--cluster-option", "interface=lo", "--cluster-option", f"job_name={name}"]
    # longer than the test waits for the run: a run whose jobs are gone must stop because
    # Slurm lists none of them, not because --wait-workers ran out
    args += ["--wait-workers", "600"]
    return subprocess.Popen(
        args,
        env=dict(os.environ, **fake),
        stdout=open(tmp_path / "stdout", "w"),  # noqa: SIM115 - closed with the process
        stderr=open(tmp_path / "stderr", "w"),  # noqa: SIM115
        cwd=cwd,
        start_new_session=True,
    )


def _wait_for(cond, run: subprocess.Popen, what: str, tries: int = 2400) -> None:
    for _ in range(tries):
        if cond():
            return
        assert run.poll() is None, f"the run ended before {what}"
        time.sleep(0.05)
    raise AssertionError(f"never: {what}")


@pytest.mark.parametrize("how", ["sigterm", "jobs_gone"])
def test_a_terminated_run_or_one_whose_jobs_are_gone_stops_cleanly(tmp_path, slurm, how):
    """SIGTERM (an allocation's end, ``timeout``) stops a --cluster run as Ctrl-C does: exit
    143, run.json written, its jobs cancelled.  A run whose jobs all end (walltime, a
    cancel) does not wait forever: exit 1 with one line naming the jobs, run.json written."""
    name = f"pipeline-test-{secrets.token_hex(4)}"
    out = tmp_path / "o"
    run = _start_run(tmp_path, name, out, 2, {**FAKE_ENV, "PIPELINE_FAKE_ITERATIONS": "16"})
    try:
        _wait_for(lambda: any(out.glob("ex/*.mcap")), run, "a first archive")
        ids = _squeue(name)
        assert len(ids) == 2
        if how == "sigterm":
            os.kill(run.pid, signal.SIGTERM)
        else:
            subprocess.run(["scancel", *ids], check=True, timeout=30)
        run.wait(timeout=120)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
        if _squeue(name):
            subprocess.run(["scancel", "--name", name], timeout=30)
    err = (tmp_path / "stderr").read_text()
    log = json.loads((out / "ex" / "run.json").read_text())
    assert not log["complete"] and 1 <= len(log["cases"]) < 6, log
    assert _left_after_completing(name) == []
    if how == "sigterm":
        assert run.returncode == 128 + signal.SIGTERM, err
        assert {_job_state(i) for i in ids} == {"CANCELLED"}
    else:
        assert run.returncode == 1, err
        assert f"error: no worker of the Slurm cluster is left: its jobs {','.join(ids)}" in err
    assert "interrupted: " in err and os.listdir(tmp_path / "cwd") == []


def _cancel_mid_case(address: str, run: subprocess.Popen, lines: list, out: Path, name: str):
    """Once the first case archive is under ``out``, wait for a case without an archive
    between SCA iterations 2 and 5 (of 8: its worker is computing it, with seconds to go)
    and ``scancel`` that worker's job, after checking that it is one of the run's own jobs
    (named ``name``).  Returns (the case id, the job id)."""
    from distributed import Client

    pattern = re.compile(r": \S+ Q=\S+ ([0-9a-f]{12}): it ([0-9]+) E=")
    with Client(address, timeout=30, set_as_default=False) as c:
        # the run's own scheduler allows the embedded cluster's worker losses per case
        allowed = c.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
        assert allowed == X.WORKER_LOSSES_ALLOWED
        for _ in range(2400):
            assert run.poll() is None, "the run ended before a job was cancelled"
            archived = {p.stem.rsplit("_", 1)[-1] for p in out.glob("ex/*.mcap")}
            latest: dict = {}  # case id -> its last iteration seen
            for m in filter(None, map(pattern.search, list(lines))):
                latest[m.group(1)] = int(m.group(2))
            mid = [k for k, it in latest.items() if 2 <= it <= 5 and k not in archived]
            busy = {
                cid: w
                for w, keys in c.processing().items()
                for cid in mid
                if any(cid in str(k) for k in keys)
            }
            if archived and busy:
                cid, worker = next(iter(busy.items()))
                # a lambda goes by value, its os by reference: the worker's own environment
                job = c.run(lambda: os.environ.get("SLURM_JOB_ID"), workers=[worker])[worker]
                assert job in _squeue(name), (job, name)  # never a job this test did not start
                subprocess.run(["scancel", job], check=True, timeout=30)
                return cid, job
            time.sleep(0.05)
    raise AssertionError("no case mid-way after the first archive: " + "".join(lines))


def test_a_run_on_slurm_survives_a_cancelled_job_and_matches_a_local_run(tmp_path, slurm):
    """``run --cluster slurm --cluster-jobs 2 --cluster-option interface=lo`` from an empty
    current folder: its scheduler is on 127.0.0.1, one of its two jobs is cancelled
    (``scancel``) while it computes a case, and still every case converges, the cancelled
    case was started again (attempts >= 2), no job of the run is left in Slurm, nothing is
    written in the current folder, the jobs' logs are under ``--out``, and the archives diff
    clean against an embedded LocalCluster run."""
    study = tmp_path / "ex.toml"
    study.write_text(STUDY)
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    name = f"pipeline-test-{secrets.token_hex(4)}"
    env = dict(os.environ, **FAKE_ENV)
    a, b = tmp_path / "a", tmp_path / "b"
    run = subprocess.Popen(
        [
            sys.executable,
            str(driver),
            "run",
            str(study),
            "--out",
            str(a),
            "--cluster",
            "slurm",
            "--cluster-jobs",
            "2",
            "--cluster-option",
            "interface=lo",
            "--cluster-option",
            f"job_name={name}",
            "--wait-workers",
            "120",
            "--rerun",
            "off",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        start_new_session=True,
    )
    lines: list = []
    try:
        threading.Thread(
            target=lambda: lines.extend(iter(run.stderr.readline, "")), daemon=True
        ).start()
        first = run.stdout.readline()  # "study ex: 6 cases -> ... (Slurm cluster tcp://...)"
        m = re.search(r"Slurm cluster (tcp://[0-9.]+:\d+), 2 jobs (\S+) (\S+), logs in", first)
        assert m, first + "".join(lines)
        address, ids = m.group(1), m.group(3).split(",")
        assert address.startswith("tcp://127.0.0.1:") and m.group(2) == name
        cid, job = _cancel_mid_case(address, run, lines, a, name)
        rest = run.stdout.read()
        run.wait(timeout=300)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
        leftover = _left_after_completing(name, tries=30)
        if leftover:  # only this test's jobs: they carry its own name
            subprocess.run(["scancel", "--name", name], timeout=30)
    out = first + rest
    err = "".join(lines)
    assert run.returncode == 0, out + err
    assert leftover == [], f"jobs of the run left in Slurm: {leftover}"
    assert job in ids
    # the run cancelled its other job at the end (a job whose worker merely lost the
    # scheduler would have COMPLETED)
    assert {_job_state(i) for i in ids if i != job} == {"CANCELLED"}
    assert os.listdir(cwd) == []  # Slurm's slurm-JOBID.out, Dask's scratch: none here
    log = json.loads((a / "ex" / "run.json").read_text())
    assert log["complete"] and log["all_converged"] and len(log["cases"]) == 6
    assert all(c["outcome"] == "converged" for c in log["cases"]), log["cases"]
    by_id = {c["case_id"]: c for c in log["cases"]}
    assert by_id[cid]["attempts"] >= 2, by_id[cid]
    assert all(c["worker"].startswith("tcp://127.0.0.1:") for c in log["cases"])
    logs = a / X.JOB_LOGS_DIR
    for i in ids:  # the jobs' own logs, kept under --out
        assert (logs / f"{name}-{i}.err").is_file() and (logs / f"{name}-{i}.out").is_file()
    assert "Start worker at" in (logs / f"{name}-{ids[0]}.err").read_text()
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
        cwd=cwd,
    )
    assert local.returncode == 0, local.stdout + local.stderr
    diff = subprocess.run(
        [sys.executable, "-m", "pipeline", "diff", str(a / "ex"), str(b / "ex")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )
    assert diff.returncode == 0, diff.stdout + diff.stderr
    assert "DIFF" not in diff.stdout
    assert os.listdir(cwd) == []
