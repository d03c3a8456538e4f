"""Rerun live view (file sink only: never a viewer in tests) and replay from the MCAP."""

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from rrd_rows import rrd_rows

from pipeline.run import live as L
from pipeline.run import scene
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.store import archive as A

RERUN = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


@pytest.fixture
def live_case(tmp_path, fake_solver):
    """One matching case run with the default sink (save): archive + live .rrd."""
    assert S.run_study(demo_study(("matching",), (2.0,)), tmp_path, rerun="save") == 0
    mcap = next((tmp_path / "demo").glob("*.mcap"))
    return mcap, mcap.with_suffix(".rrd")


def test_live_recording_has_the_documented_entities(live_case):
    mcap, rrd = live_case
    assert rrd.is_file() and not Path(str(rrd) + ".partial").exists()
    s = L.rrd_summary(rrd)
    iters = list(range(7))  # fake stage: iterations 0..6
    for e in (
        "world/trajectory",
        "top/trajectory",
        "top/scheduled",
        "profile/speed",
        "profile/tau/ue1",
        "profile/tau/ue3",
        "profile/eta/ue2",
        "profile/eta_full",
        "metrics/energy",
        "metrics/flight_time",
        "metrics/N",
        "solver/status",
    ):
        assert s["/" + e] == iters, e
    assert s["/metrics/objective"] == iters[1:]  # NaN at iteration 0 is not plotted
    for e in ("world", "world/ue", "world/irs", "world/irs_mast", "world/endpoints", "top/ue"):
        assert s["/" + e] == [], e  # static
    f = L.rrd_summary(rrd, "flight_segment")  # the final plan's flight, segments 0..N
    N = len(A.read_archive(mcap).result.T_s)
    for e in ("world/uav", "top/uav", "world/links/direct", "world/links/irs", "flight/status"):
        assert f["/" + e] == list(range(N + 1)), e
    assert f["/flight/speed"] == list(range(N))


def test_replay_rebuilds_the_same_recording(live_case, tmp_path):
    mcap, rrd = live_case
    out = tmp_path / "replay.rrd"
    assert L.replay(mcap, save=out, spawn=False) == 0
    assert L.rrd_summary(out) == L.rrd_summary(rrd)
    # the same rows, entity by entity (the chunks' batching and row ids differ)
    assert rrd_rows(out) == rrd_rows(rrd)
    v = subprocess.run(
        [RERUN, "rrd", "verify", str(out), str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert v.returncode == 0, v.stderr


def test_replay_of_unusable_archives_is_exit_2(tmp_path, capsys):
    assert L.replay(tmp_path / "missing.mcap", save=tmp_path / "x.rrd") == 2
    p = tmp_path / "c.mcap.partial"
    p.write_bytes(b"\x89MCAP0\r\n")
    assert L.replay(p, save=tmp_path / "x.rrd") == 2
    err = capsys.readouterr().err
    assert "missing.mcap: no such archive" in err and "incomplete archive (.partial)" in err
    assert not (tmp_path / "x.rrd").exists()


class _Broken:
    """A recording stream whose viewer went away."""

    calls = 0

    def log(self, *a, **k):
        _Broken.calls += 1
        raise ConnectionError("viewer went away")

    def set_time(self, *a, **k):
        pass


def test_logger_failure_is_one_warning_and_then_inert():
    sc = demo_study().scenario.to_dict()
    with pytest.warns(RuntimeWarning, match="viewer went away") as rec:
        lg = L.SceneLogger(_Broken(), sc, name="c1")
    recs = list(fake_stage("general", demo_study().scenario, np.full(3, 1.0), None))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        for r in recs[:-1]:
            lg.on_iterate(r)
        lg.on_result(recs[-1])
    assert len(rec) == 1 and _Broken.calls == 1


def test_a_broken_live_view_never_breaks_the_archive(tmp_path, fake_solver, monkeypatch):
    import rerun as rr

    def boom(*a, **k):
        raise RuntimeError("rerun exploded")

    monkeypatch.setattr(rr, "LineStrips2D", boom)
    with pytest.warns(RuntimeWarning, match="rerun exploded"):
        assert S.run_study(demo_study(("general",), (1.0,)), tmp_path, rerun="save") == 0
    arch = A.read_archive(next((tmp_path / "demo").glob("*.mcap")))
    assert len(arch.records) == 7 and arch.result is not None


def test_sink_choices():
    with pytest.raises(ValueError, match="expected one of save, spawn, connect, serve, off"):
        L.LiveSession("viewer")
    with pytest.raises(ValueError, match="needs a URL"):
        L.LiveSession("connect")
    cmd = L.LiveSession("serve").serve_command()
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in cmd
    assert L.LiveSession("off").observer(None, Path("x.mcap")) is None


def test_profiles():
    q = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]])
    from pipeline.model.power import speeds

    assert np.array_equal(speeds(q, np.array([0.5, 0.0])), [10.0, 0.0])
    tau = np.array([[0.0, 0.2], [0.0, 0.0]])
    assert list(scene.scheduled_ue(np.array([0.5, 1.0]), tau)) == [1, -1]
