"""Reference archives in CI (issue 5 section 7): rerun the reduced study with the real solver
and diff it against the committed archives, so any numerical change shows up.

Refresh on purpose (an intended numerical change, or a package version bump, which changes
every case id), review the diff output first, then commit the new archives:

    python -m pipeline diff <fresh run>/study tests/reference/archives/study   # what changed
    python -m pipeline run tests/reference/study.toml --out tests/reference/archives --force --rerun off
    git add tests/reference/archives/study/*.mcap   (and git rm the stale ones)
"""
from pathlib import Path

import pytest

from pipeline import diff
from pipeline.config import load_study
from pipeline.runner import run_study

HERE = Path(__file__).resolve().parent / "reference"
STUDY = HERE / "study.toml"
ARCHIVES = HERE / "archives" / "study"

# Same machine: two runs are bit-identical (measured: diff clean at rtol = atol = 0).  Across
# machines BLAS/solver builds may differ in the last bits; 1e-7 relative still catches any
# modelling or algorithmic change (those move energies by >= 1e-5).
RTOL, ATOL = 1e-7, 1e-9


@pytest.mark.skipif(not ARCHIVES.is_dir(), reason="reference archives not generated yet "
                    "(see the module docstring for the command)")
def test_reference_study_reproduces_committed_archives(tmp_path, capsys):
    study = load_study(str(STUDY))
    assert run_study(study, tmp_path, rerun="off") == 0
    rc = diff.main(tmp_path / "study", ARCHIVES, rtol=RTOL, atol=ATOL)
    out = capsys.readouterr().out
    assert rc == 0, "numerical change against tests/reference (refresh on purpose: see " \
                    "tests/test_reference.py):\n" + "\n".join(l for l in out.splitlines() if l.startswith("DIFF"))
    assert f"{len(list(ARCHIVES.glob('*.mcap')))} of" in out


@pytest.mark.skipif(not ARCHIVES.is_dir(), reason="reference archives not generated yet")
def test_parallel_run_matches_the_reference(tmp_path, capsys):
    study = load_study(str(STUDY))
    assert run_study(study, tmp_path, jobs=2, rerun="off") == 0
    assert diff.main(tmp_path / "study", ARCHIVES, rtol=RTOL, atol=ATOL) == 0
