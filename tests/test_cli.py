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
    return subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env, timeout=120)


def test_help_lists_the_verbs():
    r = _run("--help")
    assert r.returncode == 0
    for verb in ("run", "list", "report", "replay", "diff", "bench"):
        assert verb in r.stdout


@pytest.mark.parametrize("args,needle", [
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
    (["bench", "--jobs", "2"], "apply to bench --studies"),
])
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
    r = _run("run", "fig2", "--out", str(out), "--set", "rate.points=3",
             "--set", "rate.draws=200")
    assert r.returncode == 0, r.stderr
    assert len(list((out / "fig2").glob("rate_curve_*.mcap"))) == 1
    assert not (out / "fig2" / "rate_curve.json").exists()
    for ext in ("png", "pdf"):
        assert (out / "figures" / f"fig2.{ext}").stat().st_size > 1000
    assert "largest gap" in r.stdout
