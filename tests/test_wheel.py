"""The package installs anywhere: a wheel built from the sources, installed into a fresh
virtual environment, lists the bundled studies and draws Fig. 1 from an unrelated folder.

The wheel is built from a copy of the files a source distribution holds (pyproject.toml,
README.md, LICENSE, pipeline/), so the check sees what a wheel really ships and writes
nothing into the repository.  pip builds it with this environment's setuptools when that
meets the build requirement, else in its usual isolated build environment.  The new virtual
environment is made without the packages of any other.  So that the install is fast (the
test takes about 7 s) and downloads nothing, the environment reads the dependencies already
installed here through one ``.pth`` file (a plain directory entry: the ``.pth`` files of
those folders, such as an editable install of this package, are not run), and this
environment's pip installs the wheel into it with ``--no-deps --no-index``.  The test
asserts that ``pipeline`` and its study files are then found in the new environment, not in
the source tree.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SDIST_FILES = ("pyproject.toml", "README.md", "LICENSE")


def _run(cmd, cwd, timeout=600):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def _can_build_here() -> bool:
    """Whether this environment's setuptools satisfies the build requirement (>= 77), so
    the wheel can be built without downloading one (``--no-build-isolation``)."""
    try:
        major = int(metadata.version("setuptools").split(".")[0])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    return major >= 77


def _build_wheel(tmp: Path) -> Path:
    src, dist = tmp / "src", tmp / "dist"
    src.mkdir()
    for name in SDIST_FILES:
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(
        ROOT / "pipeline", src / "pipeline", ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
    )
    cmd = [sys.executable, "-m", "pip", "wheel", src, "--no-deps", "-w", dist, "-q"]
    if _can_build_here():
        cmd.append("--no-build-isolation")
    out = _run(cmd, cwd=tmp)
    assert out.returncode == 0, out.stdout + out.stderr
    wheels = sorted(dist.glob("pipeline-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _fresh_venv(tmp: Path, wheel: Path) -> Path:
    venv = tmp / "venv"
    out = _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp)
    assert out.returncode == 0, out.stdout + out.stderr
    py = venv / "bin" / "python"
    got = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp)
    site = Path(got.stdout.strip())
    deps = [
        p
        for p in sys.path
        if p.endswith(("site-packages", "dist-packages"))
        and Path(p).is_dir()
        and not Path(p).resolve().is_relative_to(venv.resolve())
    ]
    (site / "_dependencies_of_the_test_env.pth").write_text("\n".join(deps) + "\n")
    out = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            py,
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            wheel,
        ],
        cwd=tmp,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return py


def test_wheel_install_lists_studies_and_draws_fig1(tmp_path):
    wheel = _build_wheel(tmp_path)
    py = _fresh_venv(tmp_path, wheel)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    where = _run(
        [py, "-c", "import pipeline.study.load as c; print(c.__file__); print(c.STUDIES_DIR)"],
        cwd=elsewhere,
    )
    assert where.returncode == 0, where.stderr
    module, studies = (Path(x) for x in where.stdout.split())
    venv = py.parent.parent
    assert module.is_relative_to(venv) and studies.is_relative_to(venv), where.stdout
    shipped = {p.name for p in studies.glob("*.toml")}
    assert {f"fig{i}.toml" for i in range(1, 8)} | {
        "robustness.toml",
        "nofly.toml",
        "discretization.toml",
        "fig7_converged.toml",
        "deployments.toml",
    } <= shipped, shipped

    listed = _run([py, "-m", "pipeline", "list", "--out", tmp_path / "out"], cwd=elsewhere)
    assert listed.returncode == 0, listed.stdout + listed.stderr
    rows = {line.split()[0]: line.split() for line in listed.stdout.splitlines() if line.strip()}
    assert rows["fig7"][1:3] == ["sca", "36"], listed.stdout
    assert rows["fig1"][1] == "map" and rows["fig2"][1:3] == ["rate", "1"], listed.stdout

    out = tmp_path / "out"
    ran = _run([py, "-m", "pipeline", "run", "fig1", "--out", out], cwd=elsewhere)
    assert ran.returncode == 0, ran.stdout + ran.stderr
    png = out / "figures" / "fig1.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert (out / "figures" / "fig1.pdf").read_bytes()[:5] == b"%PDF-"

    # a study given by its path (relative to the working folder) still works
    shutil.copy2(studies / "fig1.toml", elsewhere / "mymap.toml")
    ran = _run([py, "-m", "pipeline", "run", "mymap.toml", "--out", out], cwd=elsewhere)
    assert ran.returncode == 0, ran.stdout + ran.stderr
    assert (out / "figures" / "mymap_fig1.png").is_file()
    assert sorted(os.listdir(elsewhere)) == ["mymap.toml"]  # nothing written outside --out

    bad = _run([py, "-m", "pipeline", "run", "nosuch", "--out", out], cwd=elsewhere)
    assert bad.returncode == 2
    assert "unknown study 'nosuch'" in bad.stderr and "fig1, fig2" in bad.stderr, bad.stderr
