"""Regression diff: exit 0 agree, 1 differ (naming case and field), 2 unusable input."""

import dataclasses
import shutil

from pipeline import diff as D
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.study.stage import Result


def _run(fake_solver, out, stage=fake_stage, study=None):
    fake_solver(stage)
    assert S.run_study(study or demo_study(), out, rerun="off") == 0
    return out / "demo"


def _tweaked(**change):
    """The fake stage with the Result (or timings) changed."""

    def stage(*a, **k):
        for r in fake_stage(*a, **k):
            if isinstance(r, Result):
                r = dataclasses.replace(r, **{k: v(r) for k, v in change.items() if hasattr(r, k)})
            elif "solve_time_s" in change:
                r = dataclasses.replace(r, solve_time_s=r.solve_time_s + 9.0, build_time_s=7.0)
            yield r

    return stage


def test_two_runs_diff_clean(tmp_path, fake_solver, capsys):
    a = _run(fake_solver, tmp_path / "a")
    b = _run(fake_solver, tmp_path / "b", _tweaked(solve_time_s=None, wall_time_s=lambda r: 123.0))
    assert D.main(a, b, rtol=1e-9, atol=0.0) == 0  # timing fields and provenance ignored
    out = capsys.readouterr().out
    assert "4 of 4 cases agree" in out and "energy_j [J]" in out and "max |q_A - q_B| [m]" in out
    one = next(a.glob("matching_Q1_*.mcap"))
    assert D.main(one, b / one.name, 1e-9, 0.0) == 0


def test_an_energy_change_is_named(tmp_path, fake_solver, capsys):
    a = _run(fake_solver, tmp_path / "a")
    b = _run(fake_solver, tmp_path / "b", _tweaked(energy_j=lambda r: r.energy_j * (1 + 1e-6)))
    assert D.main(a, b, rtol=1e-9, atol=0.0) == 1
    out = capsys.readouterr().out
    cid = next(a.glob("general_Q2.5_*.mcap")).stem.rsplit("_", 1)[1]
    assert f"DIFF case {cid}: result.energy_j" in out
    assert "0 of 4 cases agree" in out
    assert D.main(a, b, rtol=1e-5, atol=0.0) == 0  # within a looser tolerance


def test_trajectory_and_status_changes(tmp_path, fake_solver, capsys):
    a = _run(fake_solver, tmp_path / "a")
    b = _run(
        fake_solver,
        tmp_path / "b",
        _tweaked(q_m=lambda r: r.q_m + 0.25, status=lambda r: "max_iterations"),
    )
    assert D.main(a, b, rtol=1e-9, atol=1e-12) == 1
    out = capsys.readouterr().out
    assert "result.q_m" in out and "result.status: 'Solved' vs 'max_iterations'" in out
    assert "0.354" in out  # largest deviation: 0.25 * sqrt(2) m


def test_case_only_in_one_folder(tmp_path, fake_solver, capsys):
    a = _run(fake_solver, tmp_path / "a")
    b = tmp_path / "b" / "demo"
    shutil.copytree(a, b)
    victim = next(b.glob("general_Q1_*.mcap"))
    victim.unlink()
    assert D.main(a, b, 1e-9, 0.0) == 1
    assert f"only in {a}" in capsys.readouterr().out


def test_unusable_inputs_exit_2(tmp_path, fake_solver, capsys):
    a = _run(fake_solver, tmp_path / "a")
    capsys.readouterr()  # the run's own output (progress on stderr) is not diff's
    one = next(a.glob("*.mcap"))
    assert D.main(tmp_path / "nope", a, 1e-9, 0.0) == 2
    assert D.main(one, a, 1e-9, 0.0) == 2  # archive vs folder
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(one.read_bytes()[:500])
    assert D.main(one, bad, 1e-9, 0.0) == 2
    b = tmp_path / "b" / "demo"
    shutil.copytree(a, b)
    (b / (one.name + ".partial")).write_bytes(b"")
    assert D.main(a, b, 1e-9, 0.0) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(l.startswith("error: ") for l in err)
    assert "no such archive" in err[0] and "corrupt archive" in err[2] and ".partial" in err[3]


def test_profile_is_printed_and_physical_absorbs_solver_tolerance(tmp_path, fake_solver, capsys):
    """Differences of the size two machines produce (measured in pipeline/diff.py) agree under
    the default profile and differ under exact; physical still names a real change."""
    a = _run(fake_solver, tmp_path / "a")
    tiny = _tweaked(
        energy_j=lambda r: r.energy_j * (1 + 3e-7),
        q_m=lambda r: r.q_m + 4e-4,
        T_s=lambda r: r.T_s + 2e-5,
        iterations=lambda r: r.iterations + 1,
        status=lambda r: "AlmostSolved",
        residuals=lambda r: {k: v * 1.5 if v < 0 else v for k, v in r.residuals.items()},
    )
    b = _run(fake_solver, tmp_path / "b", tiny)
    capsys.readouterr()
    assert D.main(a, b) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("profile physical: energy rtol 1e-05")
    assert "4 of 4 cases agree (profile physical)" in out
    assert D.main(a, b, profile="exact") == 1
    out = capsys.readouterr().out
    assert out.startswith("profile exact: rtol = 0, atol = 0") and "0 of 4 cases agree" in out
    for name, change in (
        ("energy_j", dict(energy_j=lambda r: r.energy_j * (1 + 1e-3))),
        ("q_m", dict(q_m=lambda r: r.q_m + 0.05)),
        ("T_s", dict(T_s=lambda r: r.T_s + 1e-3)),
        ("iterations", dict(iterations=lambda r: r.iterations + 3)),
        ("feasible", dict(feasible=lambda r: False)),
        ("residuals.data_mbit", dict(residuals=lambda r: dict(r.residuals, data_mbit=0.5))),
    ):
        fake_solver(_tweaked(**change))
        S.run_study(demo_study(), tmp_path / f"c_{name}", rerun="off")  # exit 1 for infeasible
        c = tmp_path / f"c_{name}" / "demo"
        capsys.readouterr()
        assert D.main(a, c) == 1, name
        assert f"result.{name}" in capsys.readouterr().out, name


def test_cli_profile_flags(tmp_path, fake_solver, capsys):
    from pipeline import cli

    a = _run(fake_solver, tmp_path / "a")
    b = _run(fake_solver, tmp_path / "b", _tweaked(energy_j=lambda r: r.energy_j * (1 + 3e-7)))
    capsys.readouterr()
    assert cli.main(["diff", str(a), str(b)]) == 0
    assert cli.main(["diff", str(a), str(b), "--profile", "exact"]) == 1
    assert cli.main(["diff", str(a), str(b), "--rtol", "1e-6"]) == 0
    assert "profile custom: rtol = 1e-06, atol = 0" in capsys.readouterr().out
    assert cli.main(["diff", str(a), str(b), "--profile", "exact", "--atol", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exclude each other" in err[0]


def test_a_closed_pipe_ends_quietly(tmp_path, fake_solver):
    """``diff A B | head``: the reader goes away; no BrokenPipeError traceback."""
    import subprocess
    import sys

    a = _run(fake_solver, tmp_path / "a")
    b = tmp_path / "b" / "demo"
    shutil.copytree(a, b)
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "diff", str(a), str(b)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    p.stdout.close()  # nobody reads: every write fails with EPIPE
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert rc == 141


def test_a_corrupt_case_in_one_folder_only_is_unusable(tmp_path, fake_solver, capsys):
    """A case present only in B is still read and verified: garbage there is exit 2, not a
    'DIFF only in' line."""
    a = _run(fake_solver, tmp_path / "a")
    b = tmp_path / "b" / "demo"
    shutil.copytree(a, b)
    (b / "matching_Q7_abcdefabcdef.mcap").write_bytes(b"not an archive")
    capsys.readouterr()
    assert D.main(a, b) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "matching_Q7_abcdefabcdef.mcap" in err[0]


def _with_coarse_phase(coarse_solves: int):
    """The fake stage with a coarse phase of ``coarse_solves`` iterates at N / 4 (coarsening
    4), a resampled iterate and one solve at N (as solvers/sca.py archives them)."""

    def stage(*a, **k):
        recs = list(fake_stage(*a, **k))
        its, res = recs[:-1], recs[-1]
        yield its[0]
        for j in range(coarse_solves):
            c = its[0]
            yield dataclasses.replace(
                c,
                iteration=1 + j,
                q_m=c.q_m[::4],
                T_s=c.T_s[::4],
                tau_s=c.tau_s[::4],
                eta_s=None,
                A=None,
                energy_j=c.energy_j * (1 - 0.1 * (j + 1)),
                solver_status="Solved",
                coarsening=4,
            )
        n = coarse_solves + 1
        yield dataclasses.replace(its[0], iteration=n, solver_status="resampled")
        for it in its[-1:]:
            n += 1
            yield dataclasses.replace(it, iteration=n)
        yield dataclasses.replace(res, iterations=n)

    return stage


def test_physical_diff_compares_iterates_within_one_phase(tmp_path, fake_solver, capsys):
    """Two more coarse iterates in B (3 against 5, within the profile's +-2): the last
    iteration number both runs have, 5, is A's result at N and a coarse iterate of N / 4
    segments in B, and at 4 A is resampled at N where B is still coarse.  The physical
    profile compares the last number whose iterates share the phase (3, coarse in both),
    and the runs agree; exact names the difference."""
    a = _run(fake_solver, tmp_path / "a", _with_coarse_phase(3))
    b = _run(fake_solver, tmp_path / "b", _with_coarse_phase(5))
    capsys.readouterr()
    assert D.main(a, b) == 0, capsys.readouterr().out
    assert D.main(a, b, profile="exact") == 1


def test_two_artifact_roots_are_compared_case_by_case(tmp_path, fake_solver, capsys):
    """Before: diff --help said "archive trees", but an artifact root (an --out folder) was
    refused ("no archives (*.mcap) in this folder").  Two roots are compared over every
    study folder; a case that two studies share (hard-linked) is compared once."""
    two = demo_study(("matching",), (1.0,), name="other")  # shares a case with demo
    roots = []
    for name, stage in (("a", fake_stage), ("b", _tweaked(energy_j=lambda r: r.energy_j * 2))):
        _run(fake_solver, tmp_path / name, stage)
        assert S.run_study(two, tmp_path / name, rerun="off") == 0
        roots.append(tmp_path / name)
    capsys.readouterr()
    assert D.main(roots[0], roots[0], rtol=0.0, atol=0.0) == 0
    assert "4 of 4 cases agree" in capsys.readouterr().out  # 4 distinct cases in 2 studies
    assert D.main(*roots, rtol=1e-9, atol=0.0) == 1
    assert "0 of 4 cases agree" in capsys.readouterr().out
    assert D.main(roots[0], roots[0] / "demo", 1e-9, 0.0) == 2  # a root against a study folder
    err = capsys.readouterr().err
    assert "(artifact root)" in err and "(study folder)" in err and "not one of each" in err


def test_a_run_named_by_the_older_identity_pairs_with_todays(
    tmp_path, fake_solver, monkeypatch, capsys
):
    """A reviewer's report: with the package version out of the case id, a run made before
    has other ids, and diff matched nothing ("only in" for every case).  Folders are paired
    by today's identity of each archive, so the two runs agree case by case."""
    from pipeline.store.provenance import package_version
    from pipeline.study import cases as C

    real = C.case_identity

    def legacy(*a, **k):  # the identity archives had when it held the package version
        return dict(real(*a, **k), package_version=package_version())

    monkeypatch.setattr(C, "case_identity", legacy)
    old = _run(fake_solver, tmp_path / "old")
    monkeypatch.setattr(C, "case_identity", real)
    new = _run(fake_solver, tmp_path / "new")
    assert {p.name for p in old.glob("*.mcap")}.isdisjoint(p.name for p in new.glob("*.mcap"))
    capsys.readouterr()
    assert D.main(old, new) == 0
    assert "4 of 4 cases agree" in capsys.readouterr().out
    # both names of one case in one folder: the current one counts, no "appears twice"
    for p in old.glob("*.mcap"):
        shutil.copy(p, new / p.name)
    assert D.main(new, new) == 0
