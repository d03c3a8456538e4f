"""The Rerun recording of a case and of a verification, read back with the Rerun SDK's own
reader (``rerun.chunk.RrdReader``): the 3-D view (z up, heights of the model), the top view
oriented like the paper, the flight of the final plan with its links, and the verification's
delivered data.  Real SCA solutions: the committed reference archives (tests/reference: 4
techniques x Q = 2, 40 Mbit, K = 2 UEs, W = 2 IRSs).  File sinks only, never a viewer."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rrd_rows import rrd_rows

from pipeline.run import live as L
from pipeline.run import scene as S
from pipeline.store.archive import read_archive
from pipeline.study.cases import VERIFY_DIR

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "tests" / "reference" / "study.toml"
ARCHIVES = ROOT / "tests" / "reference" / "archives" / "study"


def _arch(prefix: str) -> Path:
    return next(ARCHIVES.glob(f"{prefix}_Q40_*.mcap"))


def read_rrd(path: Path) -> dict:
    """entity -> list of (timelines, archetypes, rows) per chunk, rows as Python dicts."""
    from rerun.chunk import RrdReader

    out: dict = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        arche = {
            f.metadata[b"rerun:archetype"].decode()
            for f in rb.schema
            if f.metadata and b"rerun:archetype" in f.metadata
        }
        out.setdefault(chunk.entity_path, []).append(
            (tuple(chunk.timeline_names), arche, rb.to_pylist())
        )
    return out


def _static(rrd: dict, entity: str) -> dict:
    (row,) = [r for tl, _, rows in rrd[entity] if not tl for r in rows]
    return row


def _on(rrd: dict, entity: str, timeline: str) -> list:
    rows = [r for tl, _, rs in rrd[entity] if timeline in tl for r in rs]
    return sorted(rows, key=lambda r: r[timeline])


@pytest.fixture(scope="module")
def replays(tmp_path_factory):
    """technique -> (the archive, its replayed recording read back)."""
    d = tmp_path_factory.mktemp("rrd")
    got = {}
    for tech in ("matching", "general", "no_irs", "low_complexity"):
        mcap = _arch(tech)
        assert L.replay(mcap, save=d / f"{tech}.rrd") == 0
        got[tech] = (read_archive(mcap), read_rrd(d / f"{tech}.rrd"))
    return got


def test_the_3d_view_puts_everything_at_its_height(replays):
    arch, rrd = replays["matching"]
    sc = arch.scenario
    import rerun as rr

    assert rrd["/world"][0][1] == {"rerun.archetypes.ViewCoordinates"}
    assert (
        _static(rrd, "/world")["ViewCoordinates:xyz"]
        == rr.ViewCoordinates.RIGHT_HAND_Z_UP.as_arrow_array().to_pylist()
    )
    ue = np.array(_static(rrd, "/world/ue")["Points3D:positions"])
    np.testing.assert_allclose(ue, np.column_stack([sc["q_U"], np.full(2, sc["H_U"])]))
    irs = _static(rrd, "/world/irs")
    assert "rerun.archetypes.Boxes3D" in rrd["/world/irs"][0][1]
    np.testing.assert_allclose(
        np.array(irs["Boxes3D:centers"]), np.column_stack([sc["q_I"], np.full(2, sc["H_I"])])
    )
    half = np.array(irs["Boxes3D:half_sizes"])
    assert (half[:, 2] < half[:, 0] / 10).all()  # a flat panel
    ends = np.array(_static(rrd, "/world/endpoints")["Points3D:positions"])
    np.testing.assert_allclose(ends, [[*sc["q_0"], sc["H_A"]], [*sc["q_F"], sc["H_A"]]])
    # every SCA iterate's trajectory at H_A, one strip per segment, ending at the iterate's q
    its = _on(rrd, "/world/trajectory", S.TIMELINE)
    assert [r[S.TIMELINE] for r in its] == [int(i) for i in arch.iterates["iteration"]]
    last = np.array(its[-1]["LineStrips3D:strips"])
    q = arch.records[-1].q_m
    assert last.shape == (len(q) - 1, 2, 3)
    np.testing.assert_allclose(last[:, 0, :2], q[:-1], atol=1e-4)
    np.testing.assert_allclose(last[:, 1, :2], q[1:], atol=1e-4)
    assert (last[:, :, 2] == sc["H_A"]).all()


def test_strips_are_coloured_by_the_scheduled_ue(replays):
    arch, rrd = replays["general"]
    it = arch.records[-1]
    row = _on(rrd, "/world/trajectory", S.TIMELINE)[-1]
    sched = S.scheduled_ue(it.T_s, it.tau_s, it.eta_s)
    want = [
        (0xBEBEBEFF if k < 0 else int.from_bytes(bytes([*S.ue_color(int(k)), 255]), "big"))
        for k in sched
    ]
    assert row["LineStrips3D:colors"] == want
    assert len(set(want)) >= 2  # both UEs are served at some segment


def test_the_top_view_is_y_up_and_keeps_the_model_coordinates(replays):
    arch, rrd = replays["matching"]
    m = np.array(_static(rrd, "/top")["Transform3D:mat3x3"][0]).reshape(3, 3)
    np.testing.assert_array_equal(np.abs(m), np.eye(3))
    # y mirrored (Rerun's 2-D views draw y downwards), x and z kept
    assert m[0, 0] == 1 and m[1, 1] == -1 and m[2, 2] == 1
    np.testing.assert_allclose(
        np.array(_static(rrd, "/top/ue")["Points2D:positions"]), arch.scenario["q_U"]
    )
    assert len(_on(rrd, "/top/scheduled", S.TIMELINE)) == len(arch.records)


def test_the_uav_flies_the_final_plan_on_the_flight_timelines(replays):
    arch, rrd = replays["matching"]
    res, sc = arch.result, arch.scenario
    rows = _on(rrd, "/world/uav", S.FLIGHT_SEGMENT)
    assert [r[S.FLIGHT_SEGMENT] for r in rows] == list(range(len(res.T_s) + 1))
    pos = np.array([r["Points3D:positions"][0] for r in rows])
    np.testing.assert_allclose(pos[:, :2], res.q_m, atol=1e-4)
    assert (pos[:, 2] == sc["H_A"]).all()
    t = np.array([r[S.FLIGHT_TIME].total_seconds() for r in rows])
    np.testing.assert_allclose(t, np.concatenate([[0], np.cumsum(res.T_s)]), atol=1e-6)
    # the final plan is on the flight timelines too, and no SCA entity carries them
    (plan,) = _on(rrd, "/world/trajectory", S.FLIGHT_SEGMENT)
    assert plan[S.FLIGHT_SEGMENT] == 0
    for tl, _, _ in rrd["/metrics/energy"] + rrd["/profile/speed"]:
        assert S.FLIGHT_TIME not in tl
    # speeds along the flight are the plan's
    v = [r["Scalars:scalars"][0] for r in _on(rrd, "/flight/speed", S.FLIGHT_SEGMENT)]
    np.testing.assert_allclose(v, np.linalg.norm(np.diff(res.q_m, axis=0), axis=1) / res.T_s)


def _links(rrd, entity):
    """flight_segment -> list of (strip endpoints, radius) of that row."""
    return {
        r[S.FLIGHT_SEGMENT]: list(
            zip(
                [np.array(s) for s in r["LineStrips3D:strips"]],
                r["LineStrips3D:radii"] or [],
                strict=True,
            )
        )
        for r in _on(rrd, entity, S.FLIGHT_SEGMENT)
    }


def _which(points, xy) -> int:
    return int(np.argmin(np.linalg.norm(np.asarray(xy) - points[:2], axis=1)))


def test_the_drawn_links_are_segment_links_at_their_places_and_widths(replays):
    """Every technique: the strips of each segment are :func:`scene.segment_links` of the
    archived plan, from the UAV at q[n] (H_A) through the IRS (H_I) to the UE (H_U), each as
    thick as its share."""
    for tech in ("matching", "general", "no_irs", "low_complexity"):
        arch, rrd = replays[tech]
        res, sc = arch.result, arch.scenario
        r1 = S.link_radius(sc)
        want = S.segment_links(res.technique, res.T_s, res.tau_s, res.eta_s, len(sc["q_I"]))
        via, direct = _links(rrd, "/world/links/irs"), _links(rrd, "/world/links/direct")
        for n in range(len(res.T_s)):
            got = []
            for strip, radius in direct[n] + via[n]:
                np.testing.assert_allclose(strip[0], [*res.q_m[n], sc["H_A"]], atol=1e-4)
                assert strip[-1, 2] == sc["H_U"]
                k = _which(strip[-1], sc["q_U"])
                w = -1 if len(strip) == 2 else _which(strip[1], sc["q_I"])
                if w >= 0:
                    assert strip.shape == (3, 3) and strip[1, 2] == sc["H_I"]
                got.append((k, w, radius))
            assert sorted((k, w) for k, w, _ in got) == sorted((k, w) for k, w, _ in want[n])
            share = {(k, w): x for k, w, x in want[n]}
            for k, w, radius in got:
                assert radius == pytest.approx(max(r1 * share[k, w], S.LINK_FLOOR * r1), rel=1e-5)
        assert direct[len(res.T_s)] == [] and via[len(res.T_s)] == []  # at q_F, nobody
        assert sum(map(len, direct.values())) > 0, tech


def test_matching_serves_every_ue_through_an_irs(replays):
    """Matching's data ride on eta (eq. (19) per pair): a UE served in a segment has at
    least one IRS link there, and each IRS link carries eta_n,w,k of it."""
    arch, rrd = replays["matching"]
    res, sc = arch.result, arch.scenario
    via, direct = _links(rrd, "/world/links/irs"), _links(rrd, "/world/links/direct")
    pairs = 0
    for n in range(len(res.T_s)):
        served = {_which(s[-1], sc["q_U"]) for s, _ in direct[n]}
        through = {_which(s[2], sc["q_U"]) for s, _ in via[n]}
        assert served == through, n
        for s, _ in via[n]:
            w, k = _which(s[1], sc["q_I"]), _which(s[2], sc["q_U"])
            assert res.eta_s[n, w, k] > 0
        pairs += len(via[n])
    assert pairs > len(res.T_s)  # several IRSs share a segment


def test_general_links_go_through_every_irs_and_no_irs_through_none(replays):
    arch, rrd = replays["general"]
    res = arch.result
    via, direct = _links(rrd, "/world/links/irs"), _links(rrd, "/world/links/direct")
    W = len(arch.scenario["q_I"])
    assert sum(len(v) for v in direct.values()) > 0
    for n in range(len(res.T_s)):
        assert len(via[n]) == W * len(direct[n])
    _, rrd0 = replays["no_irs"]
    assert all(v == [] for v in _links(rrd0, "/world/links/irs").values())
    assert any(_links(rrd0, "/world/links/direct").values())
    # Algorithm 2: each UE through its one paired IRS, the one whose eta carries its data
    arch2, rrd2 = replays["low_complexity"]
    sc2, eta2 = arch2.scenario, arch2.result.eta_s
    for n, strips in _links(rrd2, "/world/links/irs").items():
        for s, _ in strips:
            w, k = _which(s[1], sc2["q_I"]), _which(s[2], sc2["q_U"])
            assert w == int(np.argmax(eta2[n, :, k])) and eta2[n, w, k] > 0, n
        ks = [_which(s[2], sc2["q_U"]) for s, _ in strips]
        assert len(ks) == len(set(ks)), n  # one IRS per served UE


def test_segment_links_follow_the_closed_form_link_sets():
    T = np.array([1.0, 2.0])
    tau = np.array([[0.5, 0.005], [0.0, 2.0]])
    eta = np.zeros((2, 3, 2))
    eta[0, 1, 0] = 0.4
    eta[1, 2, 1] = 1.5
    eta[1, 0, 1] = 0.001  # under 1 % of UE 2's served time: not drawn
    # matching: the data ride on eta; a UE's share is sum_w eta / T
    assert S.segment_links("matching", T, tau, eta, 3) == [
        [(0, -1, 0.4), (0, 1, 0.4)],
        [(1, -1, 0.7505), (1, 2, 0.75)],
    ]
    # general IRS usage: every IRS with the served UE; no IRS: the direct link only
    assert S.segment_links("general", T, tau, None, 2) == [
        [(0, -1, 0.5), (0, 0, 0.5), (0, 1, 0.5)],
        [(1, -1, 1.0), (1, 0, 1.0), (1, 1, 1.0)],
    ]
    assert S.segment_links("no_irs", T, tau, None, 0) == [[(0, -1, 0.5)], [(1, -1, 1.0)]]
    # Algorithm 2 without IRSs (eta None): the direct link only, like the closed form
    assert S.segment_links("low_complexity", T, tau, None, 0) == [[(0, -1, 0.5)], [(1, -1, 1.0)]]


def test_a_ue_whose_time_is_split_over_irss_keeps_its_irs_links():
    """eta spread thinly over four IRSs (each 0.5 % of T_n, 2 % in all): UE 1 is served, and
    through all four (each carries 25 % of its time), not over the direct link alone."""
    T = np.array([1.0])
    tau = np.array([[0.02]])
    eta = np.full((1, 4, 1), 0.005)
    links = S.segment_links("matching", T, tau, eta, 4)
    assert [w for _, w, _ in links[0]] == [-1, 0, 1, 2, 3]
    assert S.scheduled_ue(T, tau, eta).tolist() == [0]
    # under 1 % in all: nobody is served, and the strip is grey
    thin = np.full((1, 4, 1), 0.002)
    assert S.segment_links("matching", T, tau, thin, 4) == [[]]
    assert S.scheduled_ue(T, tau, thin).tolist() == [-1]


def test_live_and_replay_recordings_carry_the_same_flight(tmp_path, fake_solver):
    from pipeline.run import sweep
    from pipeline.run.synthetic import demo_study

    assert sweep.run_study(demo_study(("matching",), (2.0,)), tmp_path, rerun="save") == 0
    mcap = next((tmp_path / "demo").glob("*.mcap"))
    assert L.replay(mcap, save=tmp_path / "r.rrd") == 0
    live, again = mcap.with_suffix(".rrd"), tmp_path / "r.rrd"
    for tl in (S.FLIGHT_SEGMENT, S.FLIGHT_TIME, S.TIMELINE):
        assert L.rrd_summary(live, tl) == L.rrd_summary(again, tl)
    assert L.rrd_summary(again, S.FLIGHT_SEGMENT)["/world/uav"]
    # positions, radii, colours and texts alike, row by row
    assert rrd_rows(live) == rrd_rows(again)


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    """A copy of the reference archives with a 20-flight verification of each case."""
    out = tmp_path_factory.mktemp("verified") / "out"
    shutil.copytree(ARCHIVES, out / "study")
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "verify", str(STUDY), "--out", str(out)]
        + ["--flights", "20"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return out


def _verification(out: Path, tech: str) -> Path:
    return next((out / "study" / VERIFY_DIR).glob(f"{tech}_Q40_*.mcap"))


def test_a_verification_replays_delivered_data_against_q(verified, tmp_path):
    v = _verification(verified, "matching")
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "replay", str(v), "--save", str(tmp_path / "v.rrd")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "the flight of matching_Q40_" in r.stdout
    ver = read_archive(v).verification
    rrd = read_rrd(tmp_path / "v.rrd")
    D = ver["delivered_mbit"]
    assert D.shape == (20, 2)
    for k in range(2):
        rows = _on(rrd, f"/verify/delivered/ue{k + 1}", S.VERIFY_FLIGHT)
        assert [r[S.VERIFY_FLIGHT] for r in rows] == list(range(20))
        np.testing.assert_allclose([r["Scalars:scalars"][0] for r in rows], D[:, k])
        q = _on(rrd, f"/verify/Q/ue{k + 1}", S.VERIFY_FLIGHT)
        assert [r["Scalars:scalars"][0] for r in q] == [ver["Q_mbit"][k]] * 2
    assert "rerun.archetypes.BarChart" in rrd["/verify/p_met"][0][1]
    (p,) = _static(rrd, "/verify/p_met")["BarChart:values"]
    np.testing.assert_allclose(p["buffer"], ver["p_met"])
    (summary,) = _static(rrd, "/verify/summary")["TextDocument:text"]
    assert f"{ver['p_met'][0]:.4f}" in summary and "P(Q met)" in summary
    # the verified plan's flight, and the model's static scene
    N = len(read_archive(_arch("matching")).result.T_s)
    assert len(_on(rrd, "/world/uav", S.FLIGHT_SEGMENT)) == N + 1
    assert "/world/irs" in rrd


def test_a_verification_without_its_plan_replays_without_the_flight(verified, tmp_path):
    v = _verification(verified, "general")
    copy = tmp_path / "study" / VERIFY_DIR / v.name
    copy.parent.mkdir(parents=True)
    shutil.copy(v, copy)  # its plan is not beside it
    assert L.replay(copy, save=tmp_path / "v.rrd") == 0
    rrd = read_rrd(tmp_path / "v.rrd")
    assert "/world/uav" not in rrd and "/verify/delivered/ue1" in rrd
    assert "not beside it" in _static(rrd, "/verify/summary")["TextDocument:text"][0]
    # a link to the plan is not read (like every reader of a study folder)
    plan = tmp_path / "study" / read_archive(v).case["source_archive"]
    plan.symlink_to(_arch("general"))
    assert L.replay(copy, save=tmp_path / "s.rrd") == 0
    rrd = read_rrd(tmp_path / "s.rrd")
    assert "/world/uav" not in rrd
    assert "symbolic link" in _static(rrd, "/verify/summary")["TextDocument:text"][0]
    # an archive of another case under the plan's name is unusable (its id is not its name's)
    plan.unlink()
    shutil.copy(_arch("no_irs"), plan)
    assert L.replay(copy, save=tmp_path / "w.rrd") == 0
    rrd = read_rrd(tmp_path / "w.rrd")
    assert "/world/uav" not in rrd
    assert "unusable" in _static(rrd, "/verify/summary")["TextDocument:text"][0]


def test_a_plan_with_another_digest_is_not_the_plan_verified(verified):
    v = _verification(verified, "general")
    arch = read_archive(v)
    plan, note = L._verified_plan(arch, v)
    assert plan is not None and note.startswith("the flight of general_Q40_")
    arch.case["source_sha256"] = "0" * 64  # as if the plan was recomputed since
    plan, note = L._verified_plan(arch, v)
    assert plan is None and "another digest" in note


def test_every_recording_makes_its_blueprint_active(tmp_path, monkeypatch, fake_solver):
    """A blueprint sent only as the default is not shown by the web viewer when it opens the
    file by URL (it draws its own automatic layout): every sink sends it active."""
    import rerun as rr

    from pipeline.run import sweep
    from pipeline.run.synthetic import demo_study

    sent = []
    orig = rr.RecordingStream.send_blueprint

    def spy(self, bp, *a, **k):
        sent.append(k)
        return orig(self, bp, *a, **k)

    monkeypatch.setattr(rr.RecordingStream, "send_blueprint", spy)
    assert L.replay(_arch("matching"), save=tmp_path / "r.rrd") == 0
    assert sweep.run_study(demo_study(("matching",), (2.0,)), tmp_path, rerun="save") == 0
    assert len(sent) == 2 and all(k.get("make_active") is True for k in sent), sent


def test_replay_save_must_name_an_rrd(tmp_path, capsys):
    """``--save <the archive>.mcap`` replaced the record with a view; a name that does not end
    in .rrd is exit 2, one line, nothing written."""
    from pipeline.cli import main

    target = tmp_path / "plan.mcap"
    shutil.copy(_arch("matching"), target)
    before = target.read_bytes()
    assert main(["replay", str(_arch("general")), "--save", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected a file name ending in .rrd" in err[0]
    assert target.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["plan.mcap"]


def test_a_recording_made_again_in_one_thread_starts_with_no_time(tmp_path):
    """Rerun keeps set_time per thread and recording id: rebuilding the same case's recording
    twice in one thread (a client serving several runs) must not carry the first one's last
    flight time into the second's SCA rows."""
    mcap = _arch("matching")
    assert L.rebuild_rrd(shutil.copy(mcap, tmp_path / mcap.name), tmp_path) is not None
    first = rrd_rows(tmp_path / mcap.with_suffix(".rrd").name)
    assert L.rebuild_rrd(tmp_path / mcap.name, tmp_path) is not None
    again = rrd_rows(tmp_path / mcap.with_suffix(".rrd").name)
    assert again == first
    sca = [r for e, r in again if e == "/metrics/N"]
    assert sca and not any("flight_segment', " in r and "sca_iteration', " in r for r in sca)
