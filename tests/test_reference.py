r"""Reference archives in CI: rerun the reduced study with the real solver and diff it against
the committed archives under the ``physical`` profile, so any numerical change shows up on any
machine with the pinned versions (tests/reference/constraints.txt), while the last-bit
differences of another CPU's SIMD code paths do not (pipeline/diff.py, ``PHYSICAL``, gives
the measurements behind each tolerance).

Refresh on purpose (an intended numerical change, or a version bump in constraints.txt, which
also changes the package versions recorded in the archives), review the diff output first, then
commit the new archives:

    python -m pipeline diff <fresh run>/study tests/reference/archives/study   # what changed
    python -m pipeline run tests/reference/study.toml --out tests/reference/archives \
        --force --rerun off
    git add tests/reference/archives/study/*.mcap   (and git rm the stale ones)
"""

import dataclasses
from importlib import metadata
from pathlib import Path

from pipeline import diff
from pipeline.run.sweep import run_study
from pipeline.store.archive import read_archive
from pipeline.study.cases import expand_study
from pipeline.study.load import load_study

HERE = Path(__file__).resolve().parent / "reference"
STUDY = HERE / "study.toml"
ARCHIVES = HERE / "archives" / "study"
CONSTRAINTS = HERE / "constraints.txt"


def _pins() -> dict[str, str]:
    pins = {}
    for line in CONSTRAINTS.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.strip()] = version.strip()
    return pins


def _diff_lines(out: str) -> str:
    return "\n".join(l for l in out.splitlines() if l.startswith("DIFF"))


#: pinned in constraints.txt for the executor's fault handling, not for numbers: archives
#: do not record them (pipeline/store/provenance.py)
EXECUTOR_PINS = ("dask", "distributed", "dask-jobqueue")


def test_committed_archives_are_the_reference_study_made_with_the_pinned_versions():
    """Every case of the reference study has a committed, verified archive (integrity and case
    id checked by read_archive), and its provenance records the versions of constraints.txt
    that determine numbers."""
    pins = {k: v for k, v in _pins().items() if k not in EXECUTOR_PINS}
    assert {"numpy", "scipy", "clarabel"} <= set(pins)
    cases = expand_study(load_study(str(STUDY)))
    assert sorted(p.name for p in ARCHIVES.glob("*.mcap")) == sorted(c.filename for c in cases)
    for c in cases:
        prov = read_archive(ARCHIVES / c.filename).provenance
        made_with = {k: prov.get(k) for k in pins}
        assert made_with == pins, (
            f"{c.filename} was made with {made_with}, constraints.txt pins {pins}"
        )


def test_installed_versions_are_the_pinned_ones():
    """The reference diff holds for the pinned versions; install with the constraints file
    (README) to be inside that promise."""
    pins = _pins()
    installed = {name: metadata.version(name) for name in pins}
    assert installed == pins, (
        f"installed {installed}, but tests/reference was made with {pins}: "
        f"install with 'pip install -c tests/reference/constraints.txt ...'"
    )


def test_reference_study_reproduces_committed_archives(tmp_path, capsys):
    study = load_study(str(STUDY))
    assert run_study(study, tmp_path, rerun="off") == 0  # every case converged and is feasible
    capsys.readouterr()
    rc = diff.main(tmp_path / "study", ARCHIVES)  # the default profile: physical
    out = capsys.readouterr().out
    assert out.startswith("profile physical:")
    assert rc == 0, (
        "numerical change against tests/reference (refresh on purpose: see "
        "tests/test_reference.py):\n" + _diff_lines(out)
    )
    n = len(list(ARCHIVES.glob("*.mcap")))
    assert f"{n} of {n} cases agree (profile physical)" in out


def test_parallel_run_matches_the_reference(tmp_path, capsys):
    study = load_study(str(STUDY))
    assert run_study(study, tmp_path, jobs=2, rerun="off") == 0
    capsys.readouterr()
    rc = diff.main(tmp_path / "study", ARCHIVES, profile="physical")
    assert rc == 0, _diff_lines(capsys.readouterr().out)


def test_the_physical_profile_still_catches_a_model_change(tmp_path, capsys):
    """A real change of the scenario (P_c 0.1 -> 0.098 W, -2 %) moves the energies by far more
    than the physical tolerances: compared case by case (ids differ, so archive by archive),
    the diff must report it."""
    changed = tmp_path / "changed.toml"
    changed.write_text(
        STUDY.read_text(encoding="utf-8").replace("[scenario]", "[scenario]\nP_c = 0.098"),
        encoding="utf-8",
    )
    study = load_study(str(changed))
    study = dataclasses.replace(study, techniques=("general",), Q_mbit=(40.0,))
    run_study(study, tmp_path / "out", rerun="off")
    capsys.readouterr()
    (new,) = (tmp_path / "out" / "changed").glob("general_Q40_*.mcap")
    (ref,) = ARCHIVES.glob("general_Q40_*.mcap")
    assert diff.main(new, ref) == 1
    out = capsys.readouterr().out
    assert "DIFF" in out and "scenario.P_c" in out and "result.energy_j" in out
