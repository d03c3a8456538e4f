"""MCAP archive contract (docs/design.md section 3): round trip, durability, and one clear error
type."""

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.run.synthetic import fake_stage
from pipeline.store import archive as A
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

SC = Scenario()
CASE = {"study": "t", "case_id": "0123456789ab", "technique": "matching", "Q_mbit": [2.0, 2.0, 2.0]}

# awkward floats: extremes, subnormal, signed zero, non-finite, 0.1 + 0.2
AWKWARD = np.array(
    [0.1 + 0.2, 5e-324, -0.0, 1.7976931348623157e308, np.nan, np.inf, -np.inf, 1 / 3, -2.5e-17]
)


def _records(technique="matching", Q=2.0, **kw):
    return list(fake_stage(technique, SC, np.full(3, Q), SolverOptions(), **kw))


def _write(path, records, case=CASE, finish=True):
    w = A.ArchiveWriter(path, case, SC.to_dict(), A.provenance(["pytest"]))
    for r in records:
        (w.on_result if isinstance(r, Result) else w.on_iterate)(r)
    if finish:
        w.finish()
    return w


def _read(path):
    """Read a container-level test archive: these files are named freely (c.mcap), so the
    case-id check of study archives (tests/test_integrity.py) is off here."""
    return A.read_archive(path, check_identity=False)


def _same(x, y):
    if x is None or y is None:
        return x is None and y is None
    x, y = np.asarray(x, float), np.asarray(y, float)
    # bit-identical, NaN included
    return x.shape == y.shape and x.tobytes() == y.tobytes()


def test_round_trip_is_bit_identical(tmp_path):
    recs = _records()
    it0 = recs[0]
    awkward = Iterate(
        iteration=0,
        q_m=it0.q_m,
        T_s=it0.T_s,
        tau_s=it0.tau_s,
        eta_s=None,
        A=AWKWARD,
        objective_j=math.nan,
        energy_j=-math.inf,
        solver_status="initial",
        solve_time_s=0.0,
        build_time_s=math.inf,
    )
    recs = [awkward] + recs[1:]
    p = tmp_path / "c.mcap"
    _write(p, recs)
    arch = _read(p)
    assert [r.iteration for r in arch.records] == [r.iteration for r in recs[:-1]]
    for a, b in zip(recs[:-1], arch.records, strict=True):
        for f in ("q_m", "T_s", "tau_s", "eta_s", "A"):
            assert _same(getattr(a, f), getattr(b, f)), f
        for f in ("objective_j", "energy_j", "solve_time_s", "build_time_s"):
            assert np.float64(getattr(a, f)).tobytes() == np.float64(getattr(b, f)).tobytes(), f
        assert a.solver_status == b.solver_status
    assert arch.records[0].eta_s is None and arch.records[1].eta_s is not None
    assert np.signbit(arch.records[0].A[2])  # -0.0 kept
    res, back = recs[-1], arch.result
    assert isinstance(back, Result)
    for f in ("Q_mbit", "q_m", "T_s", "tau_s", "eta_s", "data_mbit"):
        assert _same(getattr(res, f), getattr(back, f)), f
    assert (back.energy_j, back.feasible, back.converged, back.iterations, back.status) == (
        res.energy_j,
        res.feasible,
        res.converged,
        res.iterations,
        res.status,
    )
    assert back.residuals == res.residuals
    # typed records: a DataFrame with one row per iteration
    df = arch.iterates
    assert list(df["iteration"]) == list(range(len(recs) - 1))
    assert df["energy_j"].dtype == np.float64 and math.isinf(df["energy_j"][0])


def test_metadata_and_layout(tmp_path):
    p = tmp_path / "c.mcap"
    recs = _records(iterations=4)
    _write(p, recs)
    arch = _read(p)
    assert arch.case["schema_version"] == A.SCHEMA_VERSION and arch.case["kind"] == "sca"
    assert arch.case["Q_mbit"] == [2.0, 2.0, 2.0] and arch.case_id == "0123456789ab"
    assert arch.scenario["q_U"] == [list(u) for u in SC.q_U] and arch.scenario["M"] == 500
    for key in (
        "package_version",
        "git_commit",
        "python",
        "numpy",
        "cvxpy",
        "clarabel",
        "rerun_sdk",
        "mcap",
        "platform",
        "command_line",
        "utc_start",
    ):
        assert key in arch.provenance, key
    assert arch.provenance["command_line"] == ["pytest"]
    with open(p, "rb") as fh:
        r = make_reader(fh)
        summary = r.get_summary()
        # one chunk per iteration plus one for the result; zstd everywhere
        assert summary.statistics.chunk_count == len(recs)
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert {s.encoding for s in schemas.values()} == {"jsonschema"}
        assert json.loads(schemas["pipeline.sca_iterate"].data)["type"] == "object"
        msgs = list(r.iter_messages())
    times = [
        (c.topic, m.log_time, m.publish_time, json.loads(m.data).get("iteration"))
        for _, c, m in msgs
    ]
    assert [t[1] for t in times if t[0] == A.TOPIC_ITERATE] == [
        t[3] for t in times if t[0] == A.TOPIC_ITERATE
    ]
    assert all(t[1] == t[2] for t in times)
    assert [t[1] for t in times if t[0] == A.TOPIC_RESULT] == [4]
    # NaN is a string token, the JSON itself is strict (no NaN literal)
    first = [m for _, c, m in msgs if c.topic == A.TOPIC_ITERATE][0]
    assert json.loads(first.data, parse_constant=lambda c: pytest.fail(c))["objective_j"] == "NaN"


def test_identical_inputs_write_identical_messages(tmp_path):
    for name in ("a.mcap", "b.mcap"):
        _write(tmp_path / name, _records())

    def payloads(p):
        with open(p, "rb") as fh:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]

    assert payloads(tmp_path / "a.mcap") == payloads(tmp_path / "b.mcap")


def test_unfinished_is_partial_and_rejected(tmp_path):
    p = tmp_path / "c.mcap"
    w = _write(p, _records()[:3], finish=False)
    w.abort()
    assert not p.exists() and A.partial_path(p).exists()
    with pytest.raises(A.ArchiveError, match=r"c\.mcap: incomplete archive"):
        _read(p)
    with pytest.raises(A.ArchiveError, match=r"c\.mcap\.partial: incomplete archive \(\.partial\)"):
        _read(A.partial_path(p))


def test_a_second_writer_of_the_same_case_is_refused(tmp_path):
    p = tmp_path / "c.mcap"
    w = A.ArchiveWriter(p, CASE, SC.to_dict(), A.provenance())
    with pytest.raises(A.ArchiveBusy, match="another process"):
        A.ArchiveWriter(p, CASE, SC.to_dict(), A.provenance())
    w.abort()
    A.ArchiveWriter(p, CASE, SC.to_dict(), A.provenance()).abort()  # lock released on close


@pytest.mark.parametrize("damage", ["truncate", "garbage_tail", "flip_chunk", "empty"])
def test_corrupt_files_raise_archive_error(tmp_path, damage):
    p = tmp_path / "c.mcap"
    _write(p, _records())
    data = bytearray(p.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage_tail":
        data = data[:-40] + b"\x00" * 40
    elif damage == "flip_chunk":
        with open(p, "rb") as fh:
            ci = make_reader(fh).get_summary().chunk_indexes[1]
        mid = ci.chunk_start_offset + ci.chunk_length - 20
        for i in range(mid, mid + 8):
            data[i] ^= 0xFF
    else:
        data = b""
    p.write_bytes(bytes(data))
    with pytest.raises(A.ArchiveError, match=r"c\.mcap: corrupt"):
        _read(p)


def test_missing_file_and_missing_channel(tmp_path):
    with pytest.raises(A.ArchiveError, match="no such archive"):
        _read(tmp_path / "nope.mcap")
    p = tmp_path / "c.mcap"
    _write(p, _records()[:-1])  # no Result: /run/result has no message
    with pytest.raises(A.ArchiveError, match=r"c\.mcap: missing channel /run/result"):
        _read(p)


def test_unknown_schema_version(tmp_path, monkeypatch):
    p = tmp_path / "c.mcap"
    monkeypatch.setattr(A, "SCHEMA_VERSION", 99)
    _write(p, _records())
    with pytest.raises(A.ArchiveError, match=r"c\.mcap: unknown archive schema version 99"):
        _read(p)


def test_rate_curve_channel(tmp_path):
    x = np.linspace(0, 500, 5)
    curve = {k: x * (i + 1) / 7 for i, k in enumerate(A.RATE_FIELDS)}
    curve["p_U"] = 0.75
    p = tmp_path / "r.mcap"
    w = A.ArchiveWriter(
        p,
        dict(CASE, technique="rate_curve", Q_mbit=None),
        SC.to_dict(),
        A.provenance(),
        kind="rate",
    )
    w.on_rate_curve(curve)
    w.finish()
    arch = _read(p)
    for k in A.RATE_FIELDS:
        assert arch.rate_curve[k].to_numpy().tobytes() == np.asarray(curve[k]).tobytes()
    assert arch.rate_info == {"p_U": 0.75} and arch.result is None


def _rerun_exe():
    """The ``rerun`` CLI of the installed rerun-sdk (beside this interpreter), else on PATH."""
    import sys

    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


@pytest.mark.skipif(_rerun_exe() is None, reason="rerun CLI not installed")
def test_rerun_mcap_check_accepts_archives(tmp_path):
    exe = _rerun_exe()
    p = tmp_path / "c.mcap"
    _write(p, _records())
    ref = sorted((Path(__file__).parent / "reference" / "archives" / "study").glob("*.mcap"))[:2]
    for f in [p] + ref:  # synthetic, and real-solver archives when present
        out = subprocess.run(
            [exe, "mcap", "check", str(f)], capture_output=True, text=True, timeout=120
        )
        assert out.returncode == 0, out.stdout + out.stderr
        assert "/sca/iterate" in out.stdout and "/run/result" in out.stdout
        lines = [l for l in out.stdout.splitlines() if "/sca/" in l or "/run/" in l]
        assert all(l.split()[0] == "ok" for l in lines), out.stdout
