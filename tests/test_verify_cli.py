"""``python -m pipeline verify STUDY``: one verification archive per case and setting, cached
on rerun, verified like every archive, read by ``report``; bad settings exit 2 with one line
and nothing written.  Runs on a copy of the reference archives (tests/reference: 4
techniques x Q = 2, 40 Mbit, K = 2 UEs, W = 2 IRSs), with few flights to stay fast."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.store import archive
from pipeline.study.cases import VERIFY_DIR, expand_study
from pipeline.study.load import load_study

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "tests" / "reference" / "study.toml"
ARCHIVES = ROOT / "tests" / "reference" / "archives" / "study"


def _run(*args):
    env = dict(os.environ, PYTHONWARNINGS="default")
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=300,
    )


@pytest.fixture
def out(tmp_path):
    """An artifact root with a copy of the reference study's archives."""
    o = tmp_path / "out"
    shutil.copytree(ARCHIVES, o / "study")
    return o


def _verifications(out, study="study"):
    return sorted((out / study / VERIFY_DIR).glob("*.mcap"))


def test_one_archive_per_case_and_setting_then_cached(out):
    r = _run(
        "verify",
        str(STUDY),
        "--out",
        str(out),
        "--flights",
        "40",
        "--los",
        "fixed",
        "--los",
        "geometric",
    )
    assert r.returncode == 0, r.stderr
    files = _verifications(out)
    cases = expand_study(load_study(str(STUDY)))
    assert len(files) == 2 * len(cases) == 16
    assert r.stdout.count("[computed]") == 16
    for f in files:
        a = archive.read_archive(f)  # CRCs, digest and identity, like every archive
        v = a.verification
        assert a.case["kind"] == "verify" and a.topics == {"/verify/delivered": 1}
        assert v["delivered_mbit"].shape == (40, 2)
        assert v["settings"]["los"] in f.name and v["settings"]["flights"] == 40
        np.testing.assert_allclose(v["mean_mbit"], v["delivered_mbit"].mean(axis=0))
        src = archive.read_archive(out / "study" / a.case["source_archive"])
        assert a.case["source_case_id"] == src.case_id
        assert a.case["source_sha256"] == src.integrity["sha256"]
        np.testing.assert_allclose(v["planned_mbit"], src.result.data_mbit, rtol=1e-9)
    stamps = {f: f.stat().st_ino for f in files}
    again = _run(
        "verify",
        str(STUDY),
        "--out",
        str(out),
        "--flights",
        "40",
        "--los",
        "fixed",
        "--los",
        "geometric",
    )
    assert again.returncode == 0 and again.stdout.count("[cached]") == 16
    assert {f: f.stat().st_ino for f in _verifications(out)} == stamps
    # another setting is another archive; the first ones stay
    other = _run(
        "verify",
        str(STUDY),
        "--out",
        str(out),
        "--flights",
        "40",
        "--blockage",
        "static",
        "--blockage-cell-m",
        "5",
    )
    assert other.returncode == 0 and other.stdout.count("[computed]") == 8
    assert len(_verifications(out)) == 24
    assert len(list((out / "study" / VERIFY_DIR).glob("*static5m_*.mcap"))) == 8


def test_a_damaged_or_renamed_verification_is_never_served(out):
    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "20").returncode == 0
    files = _verifications(out)
    a, b = files[0], files[1]
    data = bytearray(a.read_bytes())
    data[len(data) // 2] ^= 0x01
    a.write_bytes(bytes(data))
    with pytest.raises(archive.ArchiveError):
        archive.read_archive(a)
    fake = a.parent / (a.name.rsplit("_", 1)[0] + "_" + "0" * 12 + ".mcap")
    shutil.copy(b, fake)  # another verification's content under a name with another id
    with pytest.raises(archive.ArchiveMismatch):
        archive.read_archive(fake)
    fake.unlink()
    r = _run("verify", str(STUDY), "--out", str(out), "--flights", "20")
    assert r.returncode == 0 and r.stdout.count("[computed]") == 1  # the damaged one only
    archive.read_archive(a)


def test_a_recomputed_source_invalidates_its_verification(out):
    from pipeline.run.verify import verify_case

    study = load_study(str(STUDY))
    case = expand_study(study)[0]
    meta, res = archive.read_verified(case.path(out))
    s = dict(study.verify.settings()[0], flights=10)
    _, how = verify_case(case, meta, res, s, out)
    assert how == "computed"
    assert verify_case(case, meta, res, s, out)[1] == "cached"
    other = dict(meta, integrity=dict(meta["integrity"], sha256="0" * 64))
    assert verify_case(case, other, res, s, out)[1] == "computed"


def test_missing_cases_are_named_and_exit_1(out):
    victim = sorted((out / "study").glob("matching_*.mcap"))[0]
    victim.unlink()
    r = _run("verify", str(STUDY), "--out", str(out), "--flights", "10")
    assert r.returncode == 1
    assert victim.name in r.stderr and "no such archive" in r.stderr
    assert len(_verifications(out)) == 7


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--flights", "1"], "verify.flights = 1"),
        (["--flights", "1000001"], "verify.flights"),
        (["--blockage-cell-m", "0"], "verify.blockage_cell_m"),
        (["--blockage-cell-m", "nan"], "verify.blockage_cell_m"),
        (["--blockage-cell-m", "1e-300"], "verify.blockage_cell_m"),
        (["--los", "sometimes"], "invalid choice"),
        (["--blockage", "buildings"], "invalid choice"),
        (["--los", "fixed", "--los", "fixed"], "verify.los"),
        (["--flights", "many"], "invalid int value"),
        (["--blockage-cell-m", "5"], "applies to static blockage only"),  # would be ignored
        # a 5,000-digit seed was echoed in full
        (["--seed", "9" * 5000], "an integer of 5,000 digits (999...); expected at most 100"),
        (["--seed", "12x"], "expected an integer, got '12x'"),
    ],
)
def test_bad_settings_exit_2_with_one_line_and_nothing_written(tmp_path, args, needle):
    o = tmp_path / "out"
    r = _run("verify", str(STUDY), "--out", str(o), *args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr
    assert r.stdout == "" and not o.exists()


def test_bad_verify_table_in_a_study_exits_2(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text(STUDY.read_text() + "\n[verify]\nblockage = ['static', 'sometimes']\n")
    o = tmp_path / "out"
    r = _run("verify", str(p), "--out", str(o))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1
    assert "verify.blockage" in r.stderr and not o.exists()
    r = _run("verify", "fig2", "--out", str(o))  # a rate study has no plan to verify
    assert r.returncode == 2 and "SCA" in r.stderr and not o.exists()


def test_report_reads_the_verifications_and_draws_robustness(tmp_path):
    """A study named robustness (here the reference study's cases, chi = 0 only) gets its
    figures (a)-(c), the table behind (b) and the statement; every verified study its table."""
    from pipeline.report import build_report

    o = tmp_path / "out"
    shutil.copytree(ARCHIVES, o / "robustness")
    study = tmp_path / "robustness.toml"
    shutil.copy(STUDY, study)
    r = _run(
        "verify",
        str(study),
        "--out",
        str(o),
        "--flights",
        "40",
        "--los",
        "fixed",
        "--los",
        "geometric",
        "--blockage",
        "independent",
        "--blockage",
        "static",
    )
    assert r.returncode == 0, r.stderr
    assert build_report(o, allow_missing=True) == 0
    md = (o / "report.md").read_text()
    assert "## Is Q really met?" in md and "### Study `robustness`" in md
    assert "## Robustness: the data margin chi" in md
    assert "**Are the IRS techniques more robust than no IRS?**" in md
    for name in ("robustness_a", "robustness_b", "robustness_c"):
        assert (o / "figures" / f"{name}.png").stat().st_size > 0
    table = [
        ln for ln in md.splitlines() if ln.startswith("| fixed/") or ln.startswith("| geometric/")
    ]
    assert len(table) == 4 * 4 * 2  # settings x techniques x Q
    # every file read is counted: the 8 cases and their 32 verifications (before: only the
    # archives the figures read, here none)
    n_files = len(list(o.glob("*/*.mcap"))) + len(list(o.glob(f"*/{VERIFY_DIR}/*.mcap")))
    assert n_files == 8 + 32 and f"{n_files} archive files read" in md


def test_a_verification_whose_source_is_gone_is_stale_not_drawn(out):
    from pipeline.report.verification import delivery_section, read_verifications

    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "10").returncode == 0
    found, left_out = read_verifications(out)
    assert len(found) == 8 and left_out == []
    victim = sorted((out / "study").glob("no_irs_*.mcap"))[0]
    victim.unlink()
    found, left_out = read_verifications(out)
    assert len(found) == 7 and len(left_out) == 1
    assert left_out[0].startswith("stale: ") and victim.name in left_out[0]
    assert any("stale" in line for line in delivery_section(found, left_out))


def test_verifying_again_with_other_settings_draws_one_per_case_and_setting(out):
    """verify with 10 flights, then again with 30 (another seed): both sets of archives stay,
    but the report draws one per case and LoS/blockage setting -- the one with more flights
    -- and lists the other; before, a table cell took whichever file sorted first and the
    robustness figures drew both."""
    from pipeline.report.verification import delivery_section, read_verifications

    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "10").returncode == 0
    assert (
        _run("verify", str(STUDY), "--out", str(out), "--flights", "30", "--seed", "5").returncode
        == 0
    )
    assert len(_verifications(out)) == 16
    found, left_out = read_verifications(out)
    assert len(found) == 8 and len({(x.technique, x.Q, x.chi, x.setting) for x in found}) == 8
    assert {int(x.v["settings"]["flights"]) for x in found} == {30}
    assert len(left_out) == 8 and all(
        p.startswith("superseded: ") and "(10 flights, seed " in p for p in left_out
    )
    md = "\n".join(delivery_section(found, left_out))
    assert "8 verifications, 30 flights each." in md and md.count("- superseded: ") == 8


def test_the_verification_of_an_infeasible_plan_is_listed_not_drawn(out, monkeypatch):
    """A plan that misses Q in closed form (outcome infeasible) fails in every flight for a
    reason that is not the channel; the report names it instead of counting it as a
    P(Q met) of the technique.  (The reference archives are all converged, so the judgement
    of the no-IRS ones is replaced here.)"""
    from pipeline.report import verification as delivery
    from pipeline.study import outcomes

    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "10").returncode == 0
    real = outcomes.judge_result

    def judge(res):
        if res.technique != "no_irs":
            return real(res)
        return outcomes.judge(False, True, "Solved", 3, {"data_mbit": 1.5})

    monkeypatch.setattr(delivery, "judge_result", judge)
    found, left_out = delivery.read_verifications(out)
    assert len(found) == 6 and {x.technique for x in found} == {
        "general",
        "matching",
        "low_complexity",
    }
    assert len(left_out) == 2 and all(
        p.startswith("infeasible plan: ") and "no_irs_Q" in p and "infeasible: " in p
        for p in left_out
    )


def test_p_q_met_of_0_or_1_shows_its_wilson_bound_not_a_zero_standard_error():
    from pipeline.report.verification import _pct

    assert _pct(0.9, 0.0095, 1000) == "0.900 ± 0.009"
    # Wilson score interval at p-hat = 1 with F = 1000: lower bound 1 / (1 + 1.96^2/1000)
    assert _pct(1.0, 0.0, 1000) == "1.000 (95 % >= 0.996)"
    assert _pct(0.0, 0.0, 20) == "0.000 (95 % <= 0.161)"  # 3.84/20 / (1 + 3.84/20)


def test_two_cases_of_a_swept_study_are_two_rows_not_one_superseded(tmp_path):
    """Before: verifications were grouped by technique, Q, chi and setting, so the
    two points of a scenario.P_c axis became one row and one "superseded" line; they are
    grouped per verified case now, and the table names the case where two share a row key."""
    import tomllib

    from pipeline.report.verification import delivery_section, read_verifications

    ref = tomllib.loads(STUDY.read_text(encoding="utf-8"))
    scen = "\n".join(f"{k} = {v!r}" for k, v in ref["scenario"].items())
    study = tmp_path / "swept.toml"
    study.write_text(
        'techniques = ["low_complexity"]\n[sweep]\nQ_mbit = [2.0]\n'
        f'"scenario.P_c" = [0.1, 0.05]\n[scenario]\n{scen}\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert (
        _run("run", str(study), "--out", str(out), "--rerun", "off", "--jobs", "1").returncode == 0
    )
    assert _run("verify", str(study), "--out", str(out), "--flights", "10").returncode == 0
    found, left_out = read_verifications(out)
    assert len(found) == 2 and len({x.source for x in found}) == 2
    assert not [p for p in left_out if p.startswith("superseded")]
    md = "\n".join(delivery_section(found, left_out))
    assert "| technique | Q [Mbit] | chi [Mbit] | case | point | " in md
    assert all(f"| {x.source} |" in md for x in found)
    # the rows name the swept value, not only the case id (a hostile tester's report)
    assert "| scenario.P_c = 0.1 |" in md and "| scenario.P_c = 0.05 |" in md


def test_the_robustness_analysis_is_not_drawn_from_mixed_cases():
    """The robustness table took chi = 0 from one case and the chi needed from another when
    the study swept a key besides chi (scenario.P_c): it is not drawn then, and says why."""
    from pipeline.report.verification import Verification, chi_is_the_axis, robustness_section

    def v(case, chi):
        return Verification(
            "robustness",
            Path(f"{case}.mcap"),
            {"source_case_id": case},
            {
                "technique": "no_irs",
                "Q_mbit": np.array([20.0]),
                "chi_mbit": chi,
                "settings": {"los": "fixed", "blockage": "static"},
            },
        )

    one = [v("a", 0.0), v("b", 2.0)]
    mixed = one + [v("c", 0.0), v("d", 2.0)]
    assert chi_is_the_axis(one) and not chi_is_the_axis(mixed)
    text = "\n".join(robustness_section(mixed, {}, str))
    assert "Not drawn: the study sweeps a key besides Q and chi" in text


def test_the_hint_names_the_study_as_run_takes_it(tmp_path):
    """A study given by path: verify suggested 'run <stem>', which fails; it names the path,
    and a bundled study by its name."""
    r = _run("verify", str(STUDY), "--out", str(tmp_path / "o"), "--flights", "10")
    assert r.returncode == 1 and f"python -m pipeline run {STUDY} --out" in r.stderr
    r = _run("verify", "fig7", "--out", str(tmp_path / "o2"), "--flights", "10")
    assert r.returncode == 1 and "python -m pipeline run fig7 --out" in r.stderr


def test_a_deployments_study_is_verified_case_by_case(tmp_path):
    """Before: verify refused a kind = "deployments" study ("has no trajectories"), though
    each of its cases is an SCA case with a plan; now each is verified and named by its
    deployment, and the report lists each verified case."""
    from pipeline.report.verification import read_verifications

    study = tmp_path / "dep.toml"
    study.write_text(
        'kind = "deployments"\ntechniques = ["low_complexity"]\n'
        "[sweep]\nQ_mbit = [10]\n[deployments]\ncount = 2\nK = 2\nW = 2\n",
        encoding="utf-8",
    )
    out = tmp_path / "out"
    r = _run("run", str(study), "--out", str(out), "--rerun", "off")
    assert r.returncode == 0
    # run prints the summary's ordering line (it said "in 0 of 0 deployments" before)
    bullet = "Q = 10 Mbit: general <= matching <= no IRS not judged: the study has no "
    assert f"dep: {bullet}" in r.stdout and bullet in (out / "dep" / "summary.md").read_text()
    r = _run("verify", str(study), "--out", str(out), "--flights", "10")
    assert r.returncode == 0, r.stderr
    assert "] d0 low_complexity Q=10 " in r.stdout and "] d1 low_complexity Q=10 " in r.stdout
    found, _ = read_verifications(out)
    cases = {c.case_id for c in expand_study(load_study(str(study)))}
    assert {x.source for x in found} == cases and len(cases) == 2
    # open_study and export read it too (before: "open_study reads the archives of SCA
    # studies"), one row per case with its deployment's number
    from pipeline.api import open_study

    t = open_study(str(study), out=out, allow_missing=False)
    assert sorted(t.results["deployment"]) == [0, 1] and set(t.results["case_id"]) == cases


def test_diff_of_a_plan_and_its_verification_is_unusable_input(out, capsys):
    """A second hostile pass: diff compared a plan with a verification archive field by
    field (exit 1, "case.kind: 'sca' vs 'verify'"); two kinds of archive are exit 2."""
    from pipeline.diff import main as diff_main

    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "10").returncode == 0
    plan = sorted((out / "study").glob("*.mcap"))[0]
    ver = _verifications(out)[0]
    assert diff_main(plan, ver) == 2
    err = capsys.readouterr().err
    assert "(kind sca)" in err and "(kind verify)" in err and "one kind" in err


def test_the_verification_of_a_plan_named_by_an_older_identity_is_stale(out, monkeypatch):
    """A reviewer's report: with the package version out of the case id, a folder can hold
    a plan under its old id beside the one run writes now; its verifications were drawn
    (twice the rows, of plans not in the figures).  A source whose name is not its current
    id makes its verification stale."""
    from pipeline.report import verification as delivery

    assert _run("verify", str(STUDY), "--out", str(out), "--flights", "10").returncode == 0
    found, left = delivery.read_verifications(out)
    assert len(found) == 8 and not [p for p in left if p.startswith("stale")]
    monkeypatch.setattr(delivery, "id_from_metadata", lambda *a: "000000000000")
    found, left = delivery.read_verifications(out)
    assert not found and len([p for p in left if p.startswith("stale")]) == 8
