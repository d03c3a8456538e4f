"""pipeline.cli: verbs, and bad input at the command line (exit 2, one line, no traceback,
nothing under --out)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="default")
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=env,
        timeout=120,
    )


def test_help_lists_the_verbs():
    r = _run("--help")
    assert r.returncode == 0
    for verb in ("run", "list", "report", "replay", "diff", "bench", "export", "verify"):
        assert verb in r.stdout


@pytest.mark.parametrize(
    "args,needle",
    [
        (["run", "no_such_study"], "fig2"),
        (["run", "fig2", "--set", "scenario.H_A=0"], "scenario.H_A"),
        (["run", "fig2", "--set", "scenario.P_c=nan"], "finite"),
        (["run", "fig2", "--set", "scenario.q_U=[]"], "non-empty"),
        (["run", "fig2", "--set", "scenario.H_I=100"], "below the UAV altitude"),
        (["run", "fig2", "--set", "scenario.kapa=1"], "did you mean scenario.kappa?"),
        (["run", "fig2", "--set", "scenario.M=[1,"], "not valid TOML"),
        (["run", "fig2", "--jobs", "0"], "--jobs"),
        (["run", "fig2", "--rerun", "bogus"], "invalid choice"),
        (["run"], "STUDY"),
        (["run", "all", "--set", "scenario.P_c=0.05"], "not to 'all'"),
        (["run", "paper", "--set", "scenario.P_c=0.05"], "not to 'paper'"),
        (["bench", "--jobs", "2"], "apply to bench --studies"),
        (["bench", "--set", "deployments.count=2"], "--set applies to bench --executor"),
        (["bench", "--executor"], "--executor takes no"),  # with the --out added below
        (["bench", "--initial", "--verifier"], "not allowed with argument"),  # one benchmark a call
        (["bench", "--studies", "--executor"], "not allowed with argument"),
        (["run", "deployments", "--set", "deployments.count=0"], "deployments.count = 0"),
        (["run", "deployments", "--set", "deployments.placement='grid'"], "near_ue, uniform"),
        (["run", "fig2", "--scheduler", "localhost"], "tcp://HOST:PORT"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, args, needle):
    out = tmp_path / "out"
    r = _run(*args, "--out", str(out)) if args != ["run"] else _run(*args)
    assert r.returncode == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert needle in lines[0]
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert not out.exists()


def test_malformed_study_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("kind = 'rate'\nscenario = {\n")
    out = tmp_path / "out"
    r = _run("run", str(p), "--out", str(out))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1
    assert str(p) in r.stderr and "malformed TOML" in r.stderr
    assert not out.exists()


def test_list_shows_the_studies(tmp_path):
    r = _run("list", "--out", str(tmp_path / "out"))
    assert r.returncode == 0 and "fig2" in r.stdout


def test_run_fig2_small(tmp_path):
    # the whole Fig. 2 path on a coarse grid: curve archived (MCAP, via the runner), figure drawn
    out = tmp_path / "out"
    r = _run("run", "fig2", "--out", str(out), "--set", "rate.points=3", "--set", "rate.draws=200")
    assert r.returncode == 0, r.stderr
    assert len(list((out / "fig2").glob("rate_curve_*.mcap"))) == 1
    assert not (out / "fig2" / "rate_curve.json").exists()
    for ext in ("png", "pdf"):
        assert (out / "figures" / f"fig2.{ext}").stat().st_size > 1000
    assert "largest gap" in r.stdout


# ------------------------------------------------- hostile input, in process (cli.main)

BIG = "1" + "0" * 400


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--set", f"scenario.H_A={BIG}"], "float range"),
        (["--set", f"sweep.Q_mbit=[{BIG}]"], "sweep.Q_mbit[0]"),
        (["--set", "scenario.P_c=0.1\nscenario.M=-5"], "one TOML value"),
        (["--set", 'figure="fig99"'], "figure = 'fig99'"),
        (["--set", "scenario.H_A=1e308"], "scenario.H_A = 1e+308"),
        (["--set", "scenario.P_c=1e300"], "scenario.P_c = 1e+300"),
        (["--set", "scenario.H_I=0", "--set", "scenario.q_I=[[10, 70]]"], "IRS-UE distance is 0"),
        (["--set", "scenario.Delta_max=1e-4"], "exceeds the limit of 20,000"),
        (["--set", "scenario.q_U=[[1e5,1e5]]"], "segments (estimate)"),
        (["--set", "solver.tsp_heuristic_above=26"], "at most 14"),
        (["--rerun", "connect", "--rerun-url", "not a url"], "--rerun-url 'not a url'"),
        (["--rerun", "connect", "--rerun-url", "http://127.0.0.1:9876/proxy"], "rerun+http://"),
        (
            ["--rerun", "connect", "--rerun-url", "rerun+http://127.0.0.1:9876"],
            "path must be /proxy",
        ),
        (["--rerun", "connect", "--rerun-url", "rerun+http://127.0.0.1:99999/proxy"], "Port"),
    ],
)
def test_hostile_run_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, args, needle):
    from pipeline.cli import main
    from pipeline.run import sweep

    def must_not_run(*a, **k):  # a regression fails here at once instead of solving fig7
        raise AssertionError("the bad input reached the sweep")

    monkeypatch.setattr(sweep, "run_studies", must_not_run)
    out = tmp_path / "out"
    assert main(["run", "fig7", "--out", str(out), *args]) == 2
    err = capsys.readouterr()
    lines = err.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err.err
    assert err.out == ""
    assert not out.exists()


def test_rerun_url_forms_rerun_accepts():
    from pipeline.cli import check_rerun_url

    for url in (
        "rerun+http://127.0.0.1:9876/proxy",
        "rerun://localhost/proxy",
        "rerun+https://[::1]:9876/proxy",
    ):
        check_rerun_url(url)  # no UsageError


def test_jobs_are_capped_at_the_distinct_cases(tmp_path, fake_solver, monkeypatch, capsys):
    """--jobs 1000 for two cases starts an embedded cluster of two workers."""
    from pipeline.run import executor, sweep
    from pipeline.run.synthetic import demo_study

    started = []
    real = executor.open_client

    def recording(jobs, scheduler=None):
        started.append(jobs)
        return real(jobs, scheduler)

    monkeypatch.setattr(executor, "open_client", recording)
    st = demo_study(("general",), (1.0, 2.0))
    assert sweep.run_studies([st], tmp_path, jobs=1000, rerun="off") == 0
    assert started == [2]
    head = capsys.readouterr().out.splitlines()[0]
    assert "(2 jobs, one per distinct case)" in head and "1000" not in head
    assert len(list((tmp_path / "demo").glob("*.mcap"))) == 2
    # all archived: the second run starts no cluster at all
    assert sweep.run_studies([st], tmp_path, jobs=1000, rerun="off") == 0
    assert started == [2]


def test_list_out_under_a_regular_file_is_exit_2(tmp_path, capsys):
    from pipeline.cli import main

    f = tmp_path / "file"
    f.write_text("x")
    assert main(["list", "--out", str(f / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --out") and "not a directory" in err[0]


@pytest.mark.parametrize("fd", [1, 2])
def test_a_closed_standard_stream_is_no_traceback(tmp_path, fd):
    """``python -m pipeline ... >&-`` (or ``2>&-``): output goes nowhere, the command still
    does its work and exits as usual."""
    out = tmp_path / "o"
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "run",
        "tests/reference/study.toml",
        "--out",
        str(out),
        "--rerun",
        "off",
        "--set",
        'techniques=["low_complexity"]',
        "--set",
        "sweep.Q_mbit=[2]",
    ]
    keep = {1: subprocess.PIPE, 2: subprocess.PIPE}
    p = subprocess.run(
        cmd, preexec_fn=lambda: os.close(fd), stdout=keep[1], stderr=keep[2], text=True, timeout=300
    )
    assert p.returncode == 0, (p.stdout, p.stderr)
    assert "Traceback" not in (p.stdout or "") + (p.stderr or "")
    assert len(list((out / "study").glob("*.mcap"))) == 1


def test_bench_studies_out_under_a_file_is_one_line(tmp_path, capsys):
    """bench --studies checks --out before any phase runs (it printed a table of failed
    phases before)."""
    from pipeline.cli import main

    f = tmp_path / "file"
    f.write_text("x")
    assert main(["bench", "--studies", "--out", str(f / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --out") and "not a directory" in err[0]


def test_ctrl_c_while_the_figures_are_drawn_says_the_cases_are_archived(
    tmp_path, fake_solver, monkeypatch, capsys
):
    """A second hostile pass: a Ctrl-C after the last case, while the figures were drawn,
    ended with "error: interrupted" alone; it says that every case is archived and how the
    figures are drawn without recomputing."""
    from pipeline.cli import main
    from pipeline.report import run_figures

    study = tmp_path / "mine.toml"
    study.write_text('techniques = ["general"]\n[sweep]\nQ_mbit = [1.0]\n', encoding="utf-8")

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(run_figures, "draw_figures", interrupted)
    out = tmp_path / "out"
    assert main(["run", str(study), "--out", str(out), "--rerun", "off"]) == 130
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == (
        f"interrupted while drawing the figures: every case is archived (run.json); "
        f"'python -m pipeline run {study} --out {out}' draws them without "
        f"recomputing"
    )
    assert len(list((out / "mine").glob("*.mcap"))) == 1


@pytest.mark.parametrize(
    "mode,extra",
    [
        ("--compile", ["--set", "scenario.M=10"]),
        ("--compile", ["--json"]),
        ("--compile", ["--jobs", "2"]),
        ("--initial", ["--set", "scenario.nonexistent=1"]),
        ("--verifier", ["--json"]),
    ],
)
def test_bench_refuses_what_a_mode_does_not_take(mode, extra, capsys):
    """Reviewers' reports: bench --compile and --initial ran (minutes) ignoring --set,
    --compile and --verifier printed text under --json."""
    from pipeline.cli import main

    assert main(["bench", mode, *extra]) == 2
    assert f"{mode} takes no" in capsys.readouterr().err
