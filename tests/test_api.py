"""pipeline.open_study (the notebook API) and ``python -m pipeline export``, on the committed
reference archives (tests/reference: 4 techniques x Q = 2, 40 Mbit, K = 2 UEs)."""

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import pipeline
from pipeline.cli import main
from pipeline.model.power import trajectory_energy
from pipeline.store.archive import ArchiveError, read_archive
from pipeline.study.schema import ConfigError

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "tests" / "reference" / "study.toml"
ARCHIVES = ROOT / "tests" / "reference" / "archives"
FOLDER = ARCHIVES / "study"
TECHNIQUES = {"general", "matching", "no_irs", "low_complexity"}


@pytest.fixture(scope="module")
def ref():
    return pipeline.open_study(str(STUDY), out=ARCHIVES)


@pytest.fixture
def copy_out(tmp_path):
    """A writable artifact root holding a copy of the reference archives."""
    out = tmp_path / "out"
    (out / "study").mkdir(parents=True)
    for p in FOLDER.glob("*.mcap"):
        shutil.copy2(p, out / "study" / p.name)
    return out


def _files(root: Path) -> set:
    return {p.relative_to(root) for p in root.rglob("*")}


# ---------------------------------------------------------------------------- results


def test_results_one_row_per_case_with_the_archived_values(ref):
    r = ref.results
    assert len(r) == 8 and ref.missing == []
    assert set(r.technique) == TECHNIQUES and sorted(set(r.Q_mbit)) == [2.0, 40.0]
    assert (r.outcome == "converged").all() and r.feasible.all()
    assert r.case_id.is_unique
    for row in r.itertuples():
        arch = read_archive(Path(row.archive))
        res = arch.result
        assert arch.case_id == row.case_id and res.technique == row.technique
        assert row.energy_j == res.energy_j  # the archived number, not a recomputation
        assert row.iterations == res.iterations and row.solver_status == res.status
        assert [row.data_ue1_mbit, row.data_ue2_mbit] == list(res.data_mbit)
        assert row.data_ue1_mbit >= row.Q_mbit and row.data_ue2_mbit >= row.Q_mbit
        assert row.N == len(res.T_s) and row.flight_time_s == pytest.approx(res.T_s.sum())
        assert row.outcome_detail.startswith("converged")
    lc = r[r.technique == "low_complexity"]
    assert (lc.iterations == 0).all() and (lc.solver_status == "closed_form").all()
    assert (lc.outcome_detail == "converged (closed form)").all()
    # more data costs energy, and the straight line at Q = 2 is the 56.6 m diagonal
    for t in TECHNIQUES:
        e = r[r.technique == t].set_index("Q_mbit").energy_j
        assert e[40.0] > e[2.0]
    assert r[r.Q_mbit == 2.0].path_length_m.to_numpy() == pytest.approx(40 * math.sqrt(2), abs=1e-3)


def test_iterates_long_form(ref):
    it = ref.iterates
    # 69: the iterates of the committed reference archives (coarse, resampled and
    # extrapolated points included)
    assert len(it) == int((ref.results.iterations + 1).sum()) == 69
    for row in ref.results.itertuples():
        mine = it[it.case_id == row.case_id]
        assert mine.iteration.tolist() == list(range(row.iterations + 1))
        assert (mine.technique == row.technique).all() and (mine.Q_mbit == row.Q_mbit).all()
        last = mine.iloc[-1]
        assert last.energy_j == pytest.approx(row.energy_j, rel=1e-12)
        assert last.flight_time_s == pytest.approx(row.flight_time_s, rel=1e-12)
        first = mine.iloc[0]
        if row.technique == "low_complexity":
            assert first.solver_status == "closed_form"
        else:
            assert first.solver_status == "initial" and math.isnan(first.objective_j)
            assert mine.solver_status.iloc[1:].isin(["Solved", "extrapolated", "resampled"]).all()
            # the coarse phase (solvers/coarse.py) before the one resampled point, then N
            k = list(mine.solver_status).index("resampled")
            assert (mine.coarsening.iloc[1:k] == 4).all() and (mine.coarsening.iloc[k:] == 1).all()
            assert (mine.N.iloc[k:] == mine.N.iloc[0]).all()
            assert mine.solver_status.iloc[-1] == "Solved"  # the result is an exact iterate
            assert (mine.ipm_iterations[mine.solver_status == "Solved"] > 0).all()
            assert mine.energy_j.iloc[-1] < mine.energy_j.iloc[0]  # the SCA lowers E_tot
    assert (it.tau_total_s <= it.flight_time_s + 1e-9).all()


# ------------------------------------------------------------------------- trajectory


def test_trajectory_segments_speed_and_schedule(ref):
    sc = ref.study.scenario
    for row in ref.results.itertuples():
        t = ref.trajectory(row.case_id)
        N = row.N
        assert t.n.tolist() == list(range(N))
        assert (t.x.iloc[0], t.y.iloc[0]) == pytest.approx(tuple(sc.q_0), abs=1e-6)
        assert (t.x_end.iloc[-1], t.y_end.iloc[-1]) == pytest.approx(tuple(sc.q_F), abs=1e-6)
        assert np.array_equal(t.x.to_numpy()[1:], t.x_end.to_numpy()[:-1])
        length = np.hypot(t.x_end - t.x, t.y_end - t.y).to_numpy()
        T = t["T"].to_numpy()
        assert (T > 0).all()
        assert t.V.to_numpy() == pytest.approx(length / T, rel=1e-12)
        assert (t.V <= sc.V_max + 1e-6).all()
        tau = t[["tau_ue1", "tau_ue2"]].to_numpy()
        assert (tau >= -1e-9).all() and (tau.sum(axis=1) <= T + 1e-9).all()  # TDMA
        q = np.vstack([t[["x", "y"]].to_numpy(), t[["x_end", "y_end"]].to_numpy()[-1:]])
        assert trajectory_energy(q, T, tau, sc) == pytest.approx(row.energy_j, rel=1e-9)
        eta = t[["eta_ue1", "eta_ue2"]].to_numpy()
        if row.technique in ("general", "no_irs"):
            assert np.isnan(eta).all()
        else:  # eta summed over the IRSs; each IRS reflects only while its UE is served
            assert (eta >= -1e-9).all() and (eta <= 2 * tau + 1e-9).all()
            assert eta.sum() > 0
        assert t.attrs["case_id"] == row.case_id and t.attrs["units"]["V"] == "m/s"


def test_trajectory_by_id_pair_or_row(ref):
    row = ref.results.iloc[1]
    by_id = ref.trajectory(row.case_id)
    pd.testing.assert_frame_equal(by_id, ref.trajectory((row.technique, row.Q_mbit)))
    pd.testing.assert_frame_equal(by_id, ref.trajectory(row))
    pd.testing.assert_frame_equal(by_id, ref.trajectory((row.technique, int(row.Q_mbit))))
    first = ref.trajectory(row.case_id, iteration=0)
    assert first.attrs["iteration"] == 0 and not first["T"].equals(by_id["T"])
    last = ref.trajectory(row.case_id, iteration=int(row.iterations))
    pd.testing.assert_frame_equal(last.reset_index(drop=True), by_id)
    with pytest.raises(KeyError, match="no case"):
        ref.trajectory(("matching", 3))
    with pytest.raises(KeyError, match="no case"):
        ref.trajectory("000000000000")
    with pytest.raises(KeyError, match="no iteration 999"):
        ref.trajectory(row.case_id, iteration=999)
    # before: 2.9999 was truncated to iteration 2 and True read as iteration 1
    for bad in (2.9999, True, "1"):
        with pytest.raises(KeyError, match="expected an integer iteration number"):
            ref.trajectory(row.case_id, iteration=bad)
    np.testing.assert_array_equal(
        ref.trajectory(row.case_id, iteration=np.int64(0)).x, first.x
    )  # a numpy integer is an integer


def test_trajectories_long_form(ref):
    tr = ref.trajectories()
    assert len(tr) == int(ref.results.N.sum())
    assert list(tr.columns[:4]) == ["study", "case_id", "technique", "Q_mbit"]
    last_n = (ref.results.set_index("case_id").N - 1).to_dict()
    assert tr.groupby("case_id").n.max().to_dict() == last_n


# ------------------------------------------------------------------ missing, rejected


def test_missing_archives_are_listed_not_served(copy_out):
    gone = next((copy_out / "study").glob("general_Q40_*.mcap"))
    gone.unlink()
    part = next((copy_out / "study").glob("no_irs_Q2_*.mcap"))
    part.rename(str(part) + ".partial")
    s = pipeline.open_study(str(STUDY), out=copy_out)
    # general Q = 40 has 10 iterates, no IRS Q = 2 has 8 (the committed archives)
    assert len(s.results) == 6 and len(s.iterates) == 69 - 10 - 8
    assert {(m.technique, m.Q_mbit) for m in s.missing} == {("general", 40.0), ("no_irs", 2.0)}
    with pytest.raises(KeyError, match="no archive"):
        s.trajectory(("general", 40))
    with pytest.raises(ArchiveError) as e:
        pipeline.open_study(str(STUDY), out=copy_out, allow_missing=False)
    msg = str(e.value)
    assert "2 of 8 archives missing" in msg and str(gone) in msg and "incomplete" in msg
    assert "\n" not in msg


def test_an_archive_failing_verification_is_an_error_naming_it(copy_out):
    bad = next((copy_out / "study").glob("matching_Q40_*.mcap"))
    b = bytearray(bad.read_bytes())
    b[len(b) // 2] ^= 0x01
    bad.write_bytes(bytes(b))
    with pytest.raises(ArchiveError, match="corrupt") as e:
        pipeline.open_study(str(STUDY), out=copy_out)
    assert str(bad) in str(e.value)


def test_another_cases_archive_under_a_name_is_rejected(copy_out):
    a = next((copy_out / "study").glob("general_Q2_*.mcap"))
    b = next((copy_out / "study").glob("general_Q40_*.mcap"))
    shutil.copy2(a, b)  # the Q = 2 result under the Q = 40 name
    with pytest.raises(ArchiveError, match="case id mismatch") as e:
        pipeline.open_study(str(STUDY), out=copy_out)
    assert b.name in str(e.value)


def test_bad_study_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="unknown study"):
        pipeline.open_study("no_such_study", out=tmp_path)
    with pytest.raises(ConfigError, match="kind = 'rate'"):
        pipeline.open_study("fig2", out=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_open_study_reads_only(ref):
    before = {p: p.stat().st_mtime_ns for p in ARCHIVES.rglob("*")}
    pipeline.open_study(str(STUDY), out=ARCHIVES).trajectories()
    assert {p: p.stat().st_mtime_ns for p in ARCHIVES.rglob("*")} == before


def test_open_study_imports_no_solver():
    code = (
        "import sys, pipeline\n"
        f"s = pipeline.open_study({str(STUDY)!r}, out={str(ARCHIVES)!r})\n"
        "s.results; s.iterates; s.trajectory(('matching', 40)); s.trajectories()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('cvxpy', 'clarabel')"
        " or m.startswith(('pipeline.solvers', 'pipeline.solvers.ratecurve')))\n"
        "print(len(s.results), bad)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "8 []"


def test_import_pipeline_stays_light():
    code = (
        "import sys, pipeline; "
        "print(sorted(m for m in sys.modules if m.startswith(('pandas', 'pipeline.'))))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


# ----------------------------------------------------------------------------- export


def test_export_csv_writes_the_same_tables(copy_out, capsys, ref):
    before = _files(copy_out)
    assert main(["export", str(STUDY), "--out", str(copy_out)]) == 0
    folder = copy_out / "study" / "export"
    names = ["results.csv", "iterates.csv", "trajectories.csv", "layouts.csv"]
    assert capsys.readouterr().out.split() == [str(folder / n) for n in names]
    assert _files(copy_out) - before == {Path("study/export")} | {
        Path("study/export") / n for n in names
    }
    res = pd.read_csv(folder / "results.csv")
    assert len(res) == 8 and (res.outcome == "converged").all()
    assert res.energy_j.to_numpy() == pytest.approx(ref.results.energy_j.to_numpy(), rel=1e-15)
    assert list(res.columns) == list(ref.results.columns)
    it = pd.read_csv(folder / "iterates.csv")
    assert len(it) == 69 and list(it.columns) == list(ref.iterates.columns)
    tr = pd.read_csv(folder / "trajectories.csv")
    assert len(tr) == int(ref.results.N.sum())
    lay = pd.read_csv(folder / "layouts.csv")  # the study's one layout: its 2 UEs, 2 IRSs
    assert list(lay.node) == ["UE", "UE", "IRS", "IRS"] and (lay.layout == 0).all()
    assert (lay.cases == 8).all()
    sc = ref.study.scenario
    assert lay[["x_m", "y_m"]].to_numpy().tolist() == [list(p) for p in (*sc.q_U, *sc.q_I)]
    # again: the tables are replaced, nothing else appears
    assert main(["export", str(STUDY), "--out", str(copy_out)]) == 0
    assert _files(copy_out) - before == {Path("study/export")} | {
        Path("study/export") / n for n in names
    }


def test_export_parquet(copy_out, ref):
    pytest.importorskip("pyarrow")
    assert main(["export", str(STUDY), "--out", str(copy_out), "--format", "parquet"]) == 0
    folder = copy_out / "study" / "export"
    res = pd.read_parquet(folder / "results.parquet")
    pd.testing.assert_frame_equal(res, ref.results.assign(archive=res.archive), check_dtype=False)
    it = pd.read_parquet(folder / "iterates.parquet")
    assert len(it) == 69 and it.iteration.dtype == np.int64
    assert len(pd.read_parquet(folder / "trajectories.parquet")) == int(ref.results.N.sum())


def test_export_parquet_without_pyarrow_is_one_line(copy_out, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pyarrow" else real(name, *a)
    )
    before = _files(copy_out)
    assert main(["export", str(STUDY), "--out", str(copy_out), "--format", "parquet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "pip install pyarrow" in err[0]
    assert _files(copy_out) == before


def test_help_lists_export(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "export" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args,needle",
    [
        (["no_such_study"], "unknown study"),
        ([str(STUDY), "--format", "xlsx"], "invalid choice"),
        (["fig2"], "kind = 'rate'"),
        (["fig7"], "none of its 36 archives"),
    ],
)
def test_export_bad_input_exits_2_with_one_line(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    assert main(["export", *args, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], captured.err
    assert captured.out == "" and not out.exists()


def test_export_missing_or_rejected_archives_exit_2_naming_them(copy_out, capsys):
    gone = next((copy_out / "study").glob("low_complexity_Q2_*.mcap"))
    gone.unlink()
    before = _files(copy_out)
    assert main(["export", str(STUDY), "--out", str(copy_out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and str(gone) in err[0] and "1 of 8 archives missing" in err[0]
    bad = next((copy_out / "study").glob("no_irs_Q40_*.mcap"))
    bad.write_bytes(bad.read_bytes()[:-100])  # truncated
    assert main(["export", str(STUDY), "--out", str(copy_out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and str(bad) in err[0]
    assert _files(copy_out) == before


def test_export_refuses_an_export_folder_linking_outside(copy_out, tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, copy_out / "study" / "export")
    assert main(["export", str(STUDY), "--out", str(copy_out)]) == 1
    err = capsys.readouterr().err
    assert "outside the artifact root" in err and list(elsewhere.iterdir()) == []


def test_each_case_has_its_own_K_in_the_tables(tmp_path):
    """Before: a scenario.q_U axis gives cases of K = 4 and K = 1; the tables used
    the study's default K (3) for every case: the K = 4 case lost its fourth UE and its eta
    was reshaped on the wrong axes, the K = 1 case raised.  Each case's archived scenario
    sets its own K now; columns run to the largest K, NaN beyond a case's own."""
    study = tmp_path / "ks.toml"
    study.write_text(
        'techniques = ["low_complexity"]\n[sweep]\nQ_mbit = [10]\n'
        '"scenario.q_U" = [[[10, 70], [70, 10], [90, 60], [40, 40]], [[50, 50]]]\n'
        "[scenario]\nq_I = [[15, 75], [65, 5], [95, 55]]\n",
        encoding="utf-8",
    )
    out = tmp_path / "out"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline",
            "run",
            str(study),
            "--out",
            str(out),
            "--rerun",
            "off",
            "--jobs",
            "1",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-800:]
    s = pipeline.open_study(str(study), out=out)
    assert s.K == 4 and "data_ue4_mbit" in s.results.columns
    for c in s.cases:
        K = len(c.archive.scenario["q_U"])
        t = s.trajectory(c.case_id)
        eta = np.asarray(c.result.eta_s, float)
        for k in range(4):
            if k < K:
                assert np.allclose(t[f"tau_ue{k + 1}"], np.asarray(c.result.tau_s)[:, k])
                assert np.allclose(t[f"eta_ue{k + 1}"], eta[:, :, k].sum(axis=1))
            else:
                assert t[f"tau_ue{k + 1}"].isna().all() and t[f"eta_ue{k + 1}"].isna().all()
    assert len(s.trajectories()) == sum(c.result.T_s.size for c in s.cases)


def test_layouts_are_one_per_distinct_set_of_positions(tmp_path, fake_solver):
    """A study whose sweep moves the UEs has a layout per position set (numbered in the
    order the cases first use them), not per case; another axis does not add layouts."""
    from pipeline.api import open_study
    from pipeline.run.sweep import run_study
    from pipeline.study.load import load_study

    path = tmp_path / "lay.toml"
    path.write_text(
        'techniques = ["general", "no_irs"]\n'
        "[sweep]\n"
        "Q_mbit = [5, 10]\n"
        '"scenario.q_U" = [[[10, 70], [70, 10]], [[20, 20], [80, 80]]]\n'
        '"solver.N_headroom" = [0.25, 0.5]\n'
    )
    out = tmp_path / "out"
    assert run_study(load_study(str(path)), out, rerun="off") == 0
    lay = open_study(str(path), out=out, allow_missing=False).layouts
    assert sorted(lay.layout.unique()) == [0, 1]
    assert (lay.cases == 2 * 2 * 2).all()  # techniques x Q x N_headroom on each layout
    ues = {
        i: lay[(lay.layout == i) & (lay.node == "UE")][["x_m", "y_m"]].to_numpy().tolist()
        for i in (0, 1)
    }
    assert ues == {0: [[10.0, 70.0], [70.0, 10.0]], 1: [[20.0, 20.0], [80.0, 80.0]]}
    irs = lay[lay.node == "IRS"]
    assert len(irs) == 2 * 4 and (irs.height_m == 20.0).all()  # the default H_I, 4 IRSs
    assert lay.dtypes["x_m"] == "float64" and lay.dtypes["cases"] == "int64"
