"""An archive proves what it is: whole-file CRCs, a content digest, and its case id checked
against its file name and its own metadata, on every read path (run's cache, list, report,
replay, diff)."""

import random
import shutil
import zlib
from pathlib import Path

import pytest

from pipeline import cli
from pipeline.report.listing import list_studies
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.store import archive as A
from pipeline.store.casestore import CaseStore
from pipeline.store.integrity import IntegrityError, check_file_crcs
from pipeline.study import cases as C


@pytest.fixture
def small(tmp_path, fake_solver):
    """A real study archive of the fake stage (a few KB): (study, out, path of one case)."""
    study = demo_study()
    out = tmp_path / "out"
    assert S.run_study(study, out, rerun="off") == 0
    case = C.expand_study(study)[0]
    return study, out, case.path(out)


def _flipped(data: bytes, bit: int) -> bytes:
    b = bytearray(data)
    b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def _assert_every_flip_rejected(path: Path, bits) -> int:
    data = path.read_bytes()
    victim = path.with_name(path.name)  # same name: the id check passes, only integrity is tested
    accepted = []
    for bit in bits:
        victim.write_bytes(_flipped(data, bit))
        try:
            A.read_archive(victim)
        except A.ArchiveError:
            continue
        accepted.append(bit)
    victim.write_bytes(data)
    assert not accepted, f"{len(accepted)} single-bit flips accepted, e.g. bit {accepted[:5]}"
    return len(list(bits))


def test_sampled_single_bit_flips_are_all_rejected(small):
    """3000 sampled bits (seeded) of a ~10 KB archive, plus every bit of its first and last 64
    bytes (magic, header, footer): none is accepted."""
    _study, _out, path = small
    n_bits = 8 * path.stat().st_size
    rng = random.Random(20261213)
    bits = set(rng.sample(range(n_bits), 3000))
    bits |= set(range(64 * 8)) | set(range(n_bits - 64 * 8, n_bits))
    assert _assert_every_flip_rejected(path, sorted(bits)) > 3000
    assert A.read_archive(path).result is not None  # the intact file still reads


@pytest.mark.slow
def test_every_single_bit_flip_is_rejected(small):
    _study, _out, path = small
    _assert_every_flip_rejected(path, range(8 * path.stat().st_size))


def test_crc_layer_names_what_failed(small):
    _s, _o, path = small
    data = path.read_bytes()
    check_file_crcs(data)
    with pytest.raises(IntegrityError, match="data-section CRC"):
        check_file_crcs(_flipped(data, 8 * 100))
    with pytest.raises(IntegrityError, match="summary CRC"):
        check_file_crcs(_flipped(data, 8 * (len(data) - 300)))
    with pytest.raises(IntegrityError, match="trailing MCAP magic"):
        check_file_crcs(data[:-3])


def test_content_digest_catches_consistent_rewrite(small):
    """A file whose CRCs were recomputed after a change (a tool rewrote it) still fails on the
    sha256 content digest: change one byte of a message inside an uncompressed copy."""
    _s, _o, path = small
    data = bytearray(path.read_bytes())
    # the metadata records are stored uncompressed: change the value of M in 'scenario' and
    # fix both CRCs, as a careless rewrite would
    kv = b"\x01\x00\x00\x00M\x03\x00\x00\x00500"  # key "M", value "500" (u32 lengths)
    j = data.find(kv)
    assert j > 0 and data.count(kv) == 1
    data[j + len(kv) - 3 : j + len(kv)] = b"510"
    footer = len(data) - 8 - 29
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    de = summary_start - 13
    data[de + 9 : de + 13] = zlib.crc32(bytes(data[:de])).to_bytes(4, "little")
    covered_end = footer + 29 - 4
    data[footer + 25 : footer + 29] = zlib.crc32(bytes(data[summary_start:covered_end])).to_bytes(
        4, "little"
    )
    path.write_bytes(bytes(data))
    check_file_crcs(bytes(data))  # the CRC layer alone is fooled...
    with pytest.raises(A.ArchiveError, match="does not match its sha256 digest"):
        A.read_archive(path)  # ...the content digest is not


def _swap_q(out: Path, study) -> tuple[Path, Path]:
    """Copy the archive of one Q over the name of another (same technique): (victim, source)."""
    cases = [c for c in C.expand_study(study) if c.technique == "general"]
    lo, hi = cases[0], cases[1]
    assert lo.Q_mbit != hi.Q_mbit
    victim, source = lo.path(out), hi.path(out)
    shutil.copyfile(source, victim)
    return victim, source


def test_a_copied_archive_is_not_served_as_another_case(small, capsys):
    study, out, _ = small
    victim, source = _swap_q(out, study)
    named = victim.stem.rsplit("_", 1)[1]
    held = source.stem.rsplit("_", 1)[1]
    with pytest.raises(
        A.ArchiveMismatch, match=f"file name says {named}, the archive holds case {held}"
    ):
        A.read_archive(victim)
    # list counts it as rejected (read-only: the file stays)
    capsys.readouterr()
    assert list_studies(out) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith("demo"))
    # demo has no study file: study, its kind from run.json, cases -, archived, partial, rejected
    assert line.split()[:6] == ["demo", "sca", "-", "3", "0", "1"], line
    assert victim.exists()
    # replay and diff exit 2 naming the file and both ids
    rc = cli.main(["replay", str(victim), "--save", str(out / "x.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        rc == 2 and len(err) == 1 and str(victim) in err[0] and named in err[0] and held in err[0]
    )
    assert not (out / "x.rrd").exists()
    assert cli.main(["diff", str(victim), str(source)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0] and held in err[0]
    # run says so in one line, moves it aside and recomputes
    assert S.run_study(study, out, rerun="off") == 0
    err = capsys.readouterr().err
    rejected_lines = [l for l in err.splitlines() if l.startswith("rejected ")]
    assert (
        len(rejected_lines) == 1 and named in rejected_lines[0] and ".rejected" in rejected_lines[0]
    )
    assert Path(str(victim) + ".rejected").is_file()
    fresh = A.read_archive(victim)
    assert (
        fresh.case_id == named and fresh.result.Q_mbit[0] != A.read_archive(source).result.Q_mbit[0]
    )


def test_edited_metadata_is_caught_by_the_recomputed_id(small):
    """An intact archive (valid CRCs and digest) whose stored id and name agree, but whose
    scenario is not the one that id stands for: the id recomputed from its metadata differs."""
    study, out, path = small
    arch = A.read_archive(path)
    edited = dict(arch.scenario, M=510)
    w = A.ArchiveWriter(
        path,
        {k: v for k, v in arch.case.items() if k not in ("kind", "schema_version")},
        edited,
        arch.provenance,
    )
    for r in arch.records:
        w.on_iterate(r)
    w.on_result(arch.result)
    w.finish()
    with pytest.raises(A.ArchiveMismatch, match="edited metadata"):
        A.read_archive(path)


def test_a_cache_hit_verifies_the_whole_file(small, capsys):
    """A flipped bit inside an iterate chunk (not the result) makes run recompute the case
    instead of reporting it archived."""
    study, out, path = small
    data = path.read_bytes()
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        ci = make_reader(fh).get_summary().chunk_indexes[1]  # iteration 1
    bit = 8 * (ci.chunk_start_offset + ci.chunk_length // 2)
    path.write_bytes(_flipped(data, bit))
    capsys.readouterr()
    assert S.run_study(study, out, rerun="off") == 0
    cap = capsys.readouterr()
    assert "rejected" in cap.err and "CRC" in cap.err
    assert A.read_archive(path).records[1].iteration == 1  # recomputed, verified


def test_schema_1_archives_are_refused(tmp_path):
    """Version 1 archives (written before checksums; tests/reference/v1_archive_sample.mcap is
    one of the reference archives of that time) carry no CRC of their data: nothing proves what
    they hold, so no reader serves them and run recomputes them."""
    p = tmp_path / "low_complexity_Q2_89b0129bb84d.mcap"
    shutil.copyfile(Path(__file__).parent / "reference" / "v1_archive_sample.mcap", p)
    with pytest.raises(A.ArchiveError, match="no data-section CRC"):
        A.read_archive(p)


def test_reference_archives_carry_an_integrity_record():
    ref = sorted((Path(__file__).parent / "reference" / "archives" / "study").glob("*.mcap"))[0]
    meta, _res = A.read_verified(ref)
    assert {"case", "scenario", "provenance", "integrity"} <= set(meta)
    assert len(meta["integrity"]["sha256"]) == 64 and meta["integrity"]["messages"] >= 2


def test_a_file_replaced_while_being_checked_is_not_moved_aside(small, monkeypatch, capsys):
    """Two runs at once: ours reads a corrupt file while the other renames a fresh archive into
    place; ours must not move the fresh one aside."""
    import os

    _study, _out, path = small
    good = path.read_bytes()
    path.write_bytes(_flipped(good, 8 * 100))
    real = A.read_verified

    def racing(p):
        try:
            return real(p)
        finally:  # the other run finishes meanwhile
            tmp = p.with_name(p.name + ".fresh")
            tmp.write_bytes(good)
            os.replace(tmp, p)

    monkeypatch.setattr(A, "read_verified", racing)
    assert CaseStore(path.parent.parent).checked(path, reject=True) is None
    assert "not moved aside: it was replaced while being checked" in capsys.readouterr().err
    assert path.read_bytes() == good and not Path(str(path) + ".rejected").exists()


def test_a_huge_file_at_an_archive_name_is_rejected_unread(small, capsys):
    """A 40 GB sparse file where an archive should be: run rejects it and recomputes, list
    counts it, diff exits 2 (before: MemoryError tracebacks)."""
    study, out, path = small
    path.unlink()
    with open(path, "wb") as fh:
        fh.truncate(40 * 2**30)
    with pytest.raises(A.ArchiveError, match="more than any archive"):
        A.read_archive(path)
    capsys.readouterr()
    assert cli.main(["diff", str(path), str(path)]) == 2
    assert S.run_study(study, out, rerun="off") == 0
    assert "rejected" in capsys.readouterr().err
    assert path.stat().st_size < 2**20 and A.read_archive(path).result is not None
