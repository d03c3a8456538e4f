"""The case store (pipeline/store/casestore.py): one place that finds a case by id anywhere
under --out, serves it, claims it, and links it into another study's folder; used by the
runner, the executor, the sweep, verify, the report and the notebook API."""

from __future__ import annotations

import os

import pytest

from pipeline.report.sources import ArchiveStore
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.store import archive as A
from pipeline.store.casestore import Busy, CaseStore, Claim, Found, link_archive
from pipeline.study import outcomes as O
from pipeline.study.cases import expand_study


def _store(out):
    """The case store of runs with the fake stage (its archives carry its fingerprint)."""
    from pipeline.run.runner import stage_fingerprint
    from pipeline.run.synthetic import fake_stage

    return CaseStore(out, fingerprint=stage_fingerprint(fake_stage))


@pytest.fixture
def ran(tmp_path, fake_solver):
    """Study "wide" run (two techniques, two Q); study "narrow" has one of its cases and was
    never run: its folder does not exist."""
    wide = demo_study(("matching", "general"), (1.0, 2.5), name="wide")
    assert S.run_study(wide, tmp_path, rerun="off") == 0
    narrow = demo_study(("general",), (2.5,), name="narrow")
    return tmp_path, wide, narrow


def test_a_case_of_another_study_is_found_served_and_linked(ran):
    out, wide, narrow = ran
    (case,) = expand_study(narrow)
    store = _store(out)
    assert store.places(case)[0] == case.path(out)
    path, res = store.find(case)
    assert path.parent.name == "wide" and res is not None
    found = store.reuse(case)
    assert isinstance(found, Found)
    assert (found.obtained, found.origin) == (O.LINKED, "linked from wide")
    assert found.path == case.path(out) and os.path.samefile(found.path, path)
    # now it is here: served as archived
    assert store.reuse(case).obtained == O.ARCHIVED


def test_obtain_claims_what_is_not_archived_and_reports_a_held_claim_busy(ran):
    out, wide, _ = ran
    other = demo_study(("no_irs",), (1.0,), name="other")
    (case,) = expand_study(other)
    store = _store(out)
    got = store.obtain(case)
    assert isinstance(got, Claim)
    try:
        held = store.obtain(case)
        assert isinstance(held, Busy) and case.case_id in held.message
    finally:
        got.release()
    # an archived case is found, not claimed; under force it is claimed again
    done = expand_study(wide)[0]
    assert isinstance(store.obtain(done), Found)
    again = store.obtain(done, force=True)
    assert isinstance(again, Claim)
    again.release()


def test_a_damaged_archive_is_moved_aside_and_not_served(ran, capsys):
    out, wide, narrow = ran
    (case,) = expand_study(narrow)
    src = out / "wide" / case.filename
    store = _store(out)
    assert store.find(case, reject=False)[0] == src  # served while intact
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0xFF
    src.write_bytes(bytes(data))
    assert store.find(case, reject=False) is None and src.exists()
    assert store.find(case) is None
    assert not src.exists() and (out / "wide" / (case.filename + ".rejected")).exists()
    assert "rejected" in capsys.readouterr().err


def test_the_report_reads_a_case_archived_under_another_study(ran):
    """Before: after `run fig7`, `report --allow-missing` said NO DATA for the Fig. 3-6
    claims although the same case ids were archived under fig7/."""
    out, wide, narrow = ran
    data = ArchiveStore(out).study("narrow", narrow)
    assert data.missing == []
    (c,) = data.cases
    assert c.path.parent.name == "wide"
    assert c.archive.result.energy_j > 0
    # nothing was written by reading
    assert not (out / "narrow").exists()


def test_a_run_of_the_second_study_links_instead_of_computing(ran, capsys):
    out, wide, narrow = ran
    assert S.run_study(narrow, out, rerun="off") == 0
    assert "linked from wide" in capsys.readouterr().out
    (case,) = expand_study(narrow)
    assert os.path.samefile(case.path(out), out / "wide" / case.filename)
    assert A.read_verified(case.path(out))[1].energy_j > 0


def test_verify_reads_a_case_archived_under_another_study(ran, capsys):
    """verify reads the case where it is archived (it links nothing into the study's folder),
    and the report finds the verified plan there by its digest."""
    from pipeline.report.verification import read_verifications
    from pipeline.run.verify import verify_study

    out, wide, narrow = ran
    settings = [narrow.verify.settings()[0] | {"flights": 20}]
    assert verify_study(narrow, out, settings) == 0
    (case,) = expand_study(narrow)
    assert not case.path(out).exists()
    assert list((out / "narrow" / "verify").glob("*.mcap"))
    found, problems = read_verifications(out)
    assert problems == [] and len(found) == 1


def test_a_stage_passed_explicitly_computes_the_cases(tmp_path):
    """The stage is an argument of the run (it travels to the workers with each case); the
    registry's dispatch is only the default.  No global is patched here: without the
    argument this study would be solved for real."""
    from pipeline.run.synthetic import fake_stage

    calls = []

    def counting(technique, sc, Q, options):
        calls.append(technique)
        return fake_stage(technique, sc, Q, options, iterations=2)

    study = demo_study(("matching", "general"), (1.0,), name="explicit")
    assert S.run_study(study, tmp_path, rerun="off", stage=counting) == 0
    assert sorted(calls) == ["general", "matching"]
    assert all(c.path(tmp_path).is_file() for c in expand_study(study))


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


def test_the_report_reads_the_current_codes_copy_and_passes_over_a_corrupt_one(ran, monkeypatch):
    """A reviewer's report: with copies in several folders the first by name was read, an
    older code's or a corrupt one (report then exited 2 though a good copy existed)."""
    import shutil

    from pipeline.store import provenance

    out, wide, narrow = ran
    (case,) = expand_study(narrow)
    good = out / "wide" / case.filename
    # "aaa" sorts first: a corrupt copy there is passed over
    (out / "aaa").mkdir()
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    (out / "aaa" / case.filename).write_bytes(bytes(data))
    assert CaseStore(out).archived(case) == good
    assert ArchiveStore(out).study("narrow", narrow).missing == []
    # a copy made by other code in "abc" is read only when no current one exists
    (out / "aaa" / case.filename).unlink()
    (out / "abc").mkdir()
    shutil.copy(good, out / "abc" / case.filename)
    monkeypatch.setattr(provenance, "_CODE_CACHE", ["0000000000000000"])
    assert CaseStore(out).archived(case) == out / "abc" / case.filename
    (out / "abc" / case.filename).unlink()
    assert CaseStore(out).archived(case) == good  # older code, still data to read
    # the study's own .partial or .rejected: a good copy elsewhere is read (a reviewer's
    # report: the report had exited 2 "incomplete archive" though fig7 held the case)
    own = case.path(out)
    own.parent.mkdir()
    A.partial_path(own).write_bytes(b"half")
    assert CaseStore(out).archived(case) == good
    # with no good copy anywhere, the study's own .partial is named; else a corrupt copy
    good.write_bytes(bytes(data))
    assert CaseStore(out).archived(case) == own
    A.partial_path(own).unlink()
    assert CaseStore(out).archived(case) == good  # the corrupt copy: the reader names it


def test_an_archive_of_a_custom_stage_is_not_served_to_the_registrys(tmp_path, capsys):
    """A reviewer's report: run_study(..., stage=fake) archives carried the registry's code
    fingerprint, and a plain run then served the fake numbers."""
    from pipeline.run.synthetic import fake_stage

    def doubled(technique, sc, Q, options):
        return fake_stage(technique, sc, Q, options, iterations=2)

    study = demo_study(("general",), (1.0,), name="custom")
    assert S.run_study(study, tmp_path, rerun="off", stage=doubled) == 0
    (case,) = expand_study(study)
    assert CaseStore(tmp_path).find(case) is None  # not the registry's stage's archive
    assert S.run_study(study, tmp_path, rerun="off", stage=doubled) == 0
    assert "[archived]" in capsys.readouterr().out  # but the same stage reuses it


def test_a_claim_is_released_when_linking_the_found_archive_fails(ran, monkeypatch):
    from pipeline.store import casestore

    out, wide, narrow = ran
    (case,) = expand_study(narrow)
    calls = []

    def reuse(self, c, since_ns=None):
        calls.append(1)
        if len(calls) == 2:  # the look after the claim
            raise OSError(21, "Is a directory")
        return None

    monkeypatch.setattr(casestore.CaseStore, "reuse", reuse)
    with pytest.raises(OSError):
        CaseStore(out).obtain(case)
    got = CaseStore(out).obtain(case)  # the claim was released
    assert isinstance(got, Claim)
    got.release()


def test_a_study_folder_that_verify_made_is_not_a_run(ran, tmp_path):
    from pipeline.report.build import _has_run
    from pipeline.run.verify import verify_study

    out, wide, narrow = ran
    settings = [narrow.verify.settings()[0] | {"flights": 20}]
    assert verify_study(narrow, out, settings) == 0
    assert (out / "narrow" / "verify").is_dir()
    assert not _has_run(out, "narrow") and _has_run(out, "wide")


def test_under_force_a_wait_serves_only_what_was_archived_meanwhile(ran):
    """A reviewer's report: after waiting for another run's claim under --force, the case's
    own older archive (the one --force was to replace) was served as fresh."""
    out, wide, _ = ran
    case = expand_study(wide)[0]
    store = _store(out)
    other = Claim(out, case.case_id, wait=False)  # another run computes the case
    assert isinstance(store.obtain(case, force=True), Busy)
    other.release()  # it ends without writing a new archive
    got = store.obtain(case, force=True, wait=True)
    assert isinstance(got, Claim)  # the old archive is not served: it is computed again
    got.release()
    # an archive written while we waited is served
    other = Claim(out, case.case_id, wait=False)
    import threading
    import time as _time

    def finish():
        _time.sleep(0.2)
        os.utime(case.path(out))  # as a fresh archive written by the other run
        other.release()

    t = threading.Thread(target=finish)
    t.start()
    got = store.obtain(case, force=True, wait=True)
    t.join()
    assert isinstance(got, Found) and got.path == case.path(out)


def test_the_report_judges_the_verification_of_the_plan_the_study_reads(ran, monkeypatch):
    """A reviewer's report: a verification was drawn as current because a copy with its
    digest survived in another study's folder, although the study now reads another plan."""
    import shutil

    from pipeline.report.verification import read_verifications
    from pipeline.run.verify import verify_study

    out, wide, narrow = ran
    (case,) = expand_study(narrow)
    settings = [narrow.verify.settings()[0] | {"flights": 20}]
    assert verify_study(narrow, out, settings) == 0
    assert len(read_verifications(out)[0]) == 1
    # "older code" copy in another folder, then the study's own newer plan
    (out / "old").mkdir()
    shutil.copy(out / "wide" / case.filename, out / "old" / case.filename)
    data = (out / "wide" / case.filename).read_bytes()
    case.path(out).parent.mkdir(exist_ok=True)
    S.run_study(narrow, out, rerun="off", force=True)  # a fresh plan in narrow/
    assert case.path(out).read_bytes() != data
    found, problems = read_verifications(out)
    assert found == [] and any("stale" in p for p in problems)
