"""pipeline.report: figures, table, report.md and the missing-archive contract."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from pipeline.report import build_report, draw_study
from pipeline.report import claims as C
from pipeline.report.sources import CaseData
from pipeline.report.style import TECHNIQUE_ORDER
from pipeline.store.archive import partial_path, read_archive

FIGURES = ("fig1", "fig2", "fig3", "fig4", "fig5", "fig6", "fig7", "convergence")


def _is_png(p: Path) -> bool:
    return p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def _is_pdf(p: Path) -> bool:
    b = p.read_bytes()
    return b[:5] == b"%PDF-" and b.rstrip().endswith(b"%%EOF") and len(b) > 3000


def test_report_draws_every_figure_as_png_and_pdf(built):
    _studies, out, rc, stdout, stderr, _bad = built
    assert rc == 0, stderr
    for f in FIGURES:
        assert _is_png(out / "figures" / f"{f}.png"), f
        assert _is_pdf(out / "figures" / f"{f}.pdf"), f
    assert not list((out / "figures").glob(".*partial*"))  # no half-written file left
    assert "report: 8 figures" in stdout


def test_report_never_imports_solvers_cvxpy_or_clarabel(built):
    _s, _o, rc, _out, stderr, bad = built
    assert rc == 0, stderr
    assert bad == [], f"report imported {bad}"


def test_energy_table_equals_archived_energies(built):
    studies, out, rc, _o, stderr, _b = built
    assert rc == 0, stderr
    df = pd.read_csv(out / "energy_table.csv", dtype={"case_id": str})
    archives = {a.case["case_id"]: a for a in map(read_archive, (out / "fig7").glob("*.mcap"))}
    assert len(df) == len(archives) == 8  # 4 techniques x 2 Q, shared by fig3/6/7: once each
    for row in df.itertuples():
        res = archives[row.case_id].result
        assert row.energy_j == res.energy_j  # bit-identical through %.17g
        assert bool(row.feasible) == res.feasible and row.iterations == res.iterations
        assert row.technique == res.technique and row.Q_mbit == res.Q_mbit[0]
    md = (out / "energy_table.md").read_text()
    for a in archives.values():
        assert f"{a.result.energy_j:.2f} ({a.result.iterations})" in md


def test_report_md_embeds_figures_claims_and_provenance(built):
    _s, out, rc, _o, stderr, _b = built
    assert rc == 0, stderr
    md = (out / "report.md").read_text()
    for f in FIGURES:
        assert f"(figures/{f}.png)" in md and (out / "figures" / f"{f}.png").is_file()
    claims = md.split("## The paper's claims vs ours")[1].split("## Provenance")[0]
    rows = [l for l in claims.splitlines() if l.startswith("| fig")]
    assert len(rows) == 7 and all(("**PASS**" in r) or ("**DIFFERS**" in r) for r in rows)
    prov = md.split("## Provenance")[1]
    some = read_archive(next((out / "fig7").glob("general_Q2_*.mcap")))
    assert some.provenance["package_version"] in prov
    assert some.provenance["utc_start"] in prov
    assert some.case["case_id"] in prov and "fig3, fig6, fig7" not in prov  # separate copies


def _everywhere(out: Path, study: str, pattern: str) -> list[Path]:
    """The archive of ``study`` matching ``pattern`` and every copy of it (one case id) under
    the other studies' folders: the report reads a case wherever it is archived."""
    name = next((out / study).glob(pattern)).name
    return sorted(out.glob(f"*/{name}"))


def test_missing_archive_is_exit_2_naming_study_and_case(tree, capsys):
    studies, out = tree
    victim = next((out / "fig7").glob("no_irs_Q40_*.mcap"))
    cid = victim.stem.rsplit("_", 1)[1]
    # the case is found under any study's folder (fig6 has it too): gone from all of them
    for copy in out.glob(f"*/{victim.name}"):
        copy.unlink()
    assert build_report(out, False, studies) == 2
    err = capsys.readouterr().err
    assert f"error: study fig7: case no_irs Q=40 Mbit (id {cid}): no archive" in err
    assert not (out / "report.md").exists() and not (out / "figures").exists()


def test_partial_archive_is_exit_2_naming_it(tree, capsys):
    studies, out = tree
    for copy in _everywhere(out, "fig3", "matching_Q40_*.mcap"):
        copy.rename(partial_path(copy))
    victim = next((out / "fig3").glob("matching_Q40_*.mcap.partial")).with_suffix("")
    assert build_report(out, False, studies) == 2
    err = capsys.readouterr().err
    assert "study fig3: case matching Q=40 Mbit" in err and "incomplete archive" in err
    assert str(partial_path(victim)) in err


def test_allow_missing_draws_what_exists_and_lists_the_rest(tree, capsys):
    studies, out = tree
    shutil.rmtree(out / "fig6")  # its cases are fig7's: Fig. 6 is drawn from fig7's folder
    for copy in _everywhere(out, "fig7", "matching_Q40_*.mcap"):
        copy.unlink()
    assert build_report(out, True, studies) == 0
    err = capsys.readouterr().err
    # the case gone from every folder is missing for each study that has it
    for study in ("fig3", "fig6", "fig7"):
        assert f"missing: study {study}: case matching Q=40 Mbit" in err
    assert sum(l.startswith("missing: ") for l in err.splitlines()) == 3
    md = (out / "report.md").read_text()
    listed = md.split("## Missing")[1].split("## Figures")[0]
    assert "study fig7: case matching Q=40 Mbit" in listed and listed.count("study fig6") == 1
    assert _is_png(out / "figures" / "fig7.png") and _is_png(out / "figures" / "fig6.png")
    df = pd.read_csv(out / "energy_table.csv")
    assert len(df) == 7


def test_an_unverifiable_legacy_json_curve_is_not_served(tree_with):
    """Early versions stored Fig. 2 as rate_curve.json, which carries no checksum or case id:
    it is not read; Fig. 2 is missing until the study is run again."""
    from pipeline.report.sources import ArchiveStore

    studies, out = tree_with("json")
    assert (out / "fig2" / "rate_curve.json").is_file()
    rc, missing = ArchiveStore(out, studies).rate_curve("fig2")
    assert rc is None and len(missing) == 1 and "no archive" in missing[0].reason


def test_missing_fig2_names_the_study(tree_with, capsys):
    studies, out = tree_with("none")
    assert build_report(out, False, studies) == 2
    assert "error: study fig2: case rate_curve" in capsys.readouterr().err


def test_each_archive_is_read_once(tree, monkeypatch):
    from pipeline.report import sources

    studies, out = tree
    seen: dict[Path, int] = {}
    real = sources.read_archive

    def counting(path):
        p = Path(path).resolve()
        seen[p] = seen.get(p, 0) + 1
        return real(path)

    monkeypatch.setattr(sources, "read_archive", counting)
    from pipeline.report.build import _Report

    rep = _Report(out, studies)
    data = rep.gather(FIGURES)  # what build_report reads before drawing
    assert rep.missing == [] and all(data[f] for f in FIGURES)
    rep.store.study("fig7")  # asked again (energy table): served from the cache
    assert len(seen) == 3 * 8 + 1 and set(seen.values()) == {1}


def test_draw_study_draws_the_figures_of_that_study(tree):
    studies, out = tree
    paths = draw_study("fig7", out, studies_dir=studies)
    assert sorted(p.name for p in paths) == [
        "convergence.pdf",
        "convergence.png",
        "fig7.pdf",
        "fig7.png",
    ]
    assert {p.name for p in draw_study("fig3", out, studies_dir=studies)} == {
        f"fig{i}.{e}" for i in (3, 4, 5) for e in ("png", "pdf")
    }  # no fig4/fig5 study file
    assert all(p.stat().st_size > 1000 for p in paths)


def test_draw_study_of_a_custom_study_uses_its_figure_key(tree):
    studies, out = tree
    text = (studies / "fig7.toml").read_text().replace("title =", 'figure = "fig7"\ntitle =')
    (studies / "mine.toml").write_text(text)
    shutil.copytree(out / "fig7", out / "mine")
    paths = draw_study("mine", out, studies_dir=studies)
    assert {p.name for p in paths} == {"mine_fig7.png", "mine_fig7.pdf"}


def test_cli_report_exit_codes(tree, monkeypatch, capsys):
    from pipeline.cli import main
    from pipeline.report import sources

    studies, out = tree
    monkeypatch.setattr(sources, "STUDIES_DIR", studies)
    for copy in _everywhere(out, "fig6", "general_Q2_*.mcap"):
        copy.unlink()
    assert main(["report", "--out", str(out)]) == 2
    assert "error: study fig6: case general Q=2 Mbit" in capsys.readouterr().err
    for s in ("fig3", "fig7", "fig2"):  # keep the --allow-missing build small: Fig. 1 + 6
        shutil.rmtree(out / s)
    assert main(["report", "--out", str(out), "--allow-missing"]) == 0
    err = capsys.readouterr().err
    assert "missing: study fig6: case general Q=2 Mbit" in err
    assert "missing: study fig7: case general Q=2 Mbit" in err
    assert _is_png(out / "figures" / "fig6.png") and (out / "report.md").is_file()


# ------------------------------------------------------------------ claims on synthetic data

SC = {
    "q_0": [0.0, 0.0],
    "q_F": [100.0, 0.0],
    "q_U": [[50.0, 30.0]],
    "q_I": [[55.0, 30.0]],
    "Delta_max": 1.0,
    "P_0": 79.86,
    "P_i": 88.63,
    "U_tip": 120.0,
    "v_0": 4.03,
    "d_0": 0.6,
    "rho": 1.225,
    "s": 0.05,
    "A_p": 0.503,
    "V_max": 30.0,
}


def _case(technique, Q, q, T, energy=1000.0, eps=1e-4, provenance=None):
    res = SimpleNamespace(
        q_m=np.asarray(q, float),
        T_s=np.asarray(T, float),
        energy_j=energy,
        feasible=True,
        status="Solved",
        iterations=3,
    )
    arch = SimpleNamespace(
        scenario=SC, result=res, case={"solver": {"epsilon": eps}}, provenance=provenance or {}
    )
    return CaseData("t", technique, Q, f"{technique}{Q}", Path("x"), arch)


def _line(v, n=100):
    q = np.column_stack([np.linspace(0, 100, n + 1), np.zeros(n + 1)])
    return q, np.full(n, 100.0 / n / v)


def test_claim_speeds_come_from_the_archive():
    """V_e and V_me are the ones the archive recorded (the model of the code that made it);
    only an archive without that record has them computed from its scenario."""
    q, T = _line(18.3)
    own = _case("matching", 1, q, T, provenance={"model": {"V_e_mps": 12.5, "V_me_mps": 7.25}})
    assert own.V_e == 12.5 and own.V_me == 7.25
    bare = _case("matching", 1, q, T)
    assert abs(bare.V_e - 18.30) < 0.01  # docs/design.md section 2
    assert abs(bare.V_me - 10.21) < 0.01


def test_claim_straight_line_at_ve():
    v_e = _case("matching", 1, *_line(18.3)).V_e
    assert abs(v_e - 18.30) < 0.01  # docs/design.md section 2: maximum-range speed 18.30 m/s
    assert C.straight_line_at_ve([_case("matching", 1, *_line(v_e))]).verdict == C.PASS
    assert C.straight_line_at_ve([_case("matching", 1, *_line(0.9 * v_e))]).verdict == C.DIFFERS
    q, T = _line(v_e)
    q[50, 1] = 5.0  # a 5 m detour: not a straight line
    assert C.straight_line_at_ve([_case("matching", 1, q, T)]).verdict == C.DIFFERS


def test_claim_shift_and_hover():
    q1, T1 = _line(18.3)
    q2 = q1.copy()
    q2[40:61, 1] = 25.0  # the path bends towards the UE at (50, 30)
    T2 = T1.copy()
    T2[45:55] = 20.0  # and lingers there
    cs = [_case("matching", 1, q1, T1), _case("matching", 100, q2, T2)]
    shift = C.shift_towards_ues(cs)
    assert shift.verdict == C.PASS and "1: 30.0" in shift.ours and "100: 5.0" in shift.ours
    assert C.slows_down(cs).verdict == C.PASS and C.hovers(cs).verdict == C.PASS
    flying = [cs[0], _case("matching", 100, *_line(10.2))]  # slower, but never below V_e / 4
    assert C.slows_down(flying).verdict == C.PASS and C.hovers(flying).verdict == C.DIFFERS
    assert C.shift_towards_ues(cs[::-1][:1] + [_case("matching", 200, q1, T1)]).verdict == C.DIFFERS


def test_claim_ordering_and_equality():
    q, T = _line(18.3)
    ok = [
        _case("general", 50, q, T, 900.0),
        _case("matching", 50, q, T, 950.0),
        _case("no_irs", 50, q, T, 1000.0),
        _case("low_complexity", 50, q, T, 990.0),
    ]
    assert C.ordering(ok).verdict == C.PASS
    bad = ok[:1] + [_case("matching", 50, q, T, 880.0)] + ok[2:]
    r = C.ordering(bad)
    assert r.verdict == C.DIFFERS and "0 of 1" in r.ours
    within_eps = ok[:1] + [_case("matching", 50, q, T, 900.0 * (1 - 5e-5))] + ok[2:]
    assert C.ordering(within_eps).verdict == C.PASS  # inside the SCA tolerance epsilon
    assert C.equal_at_low_q(ok).verdict == C.DIFFERS  # 11 % spread
    same = [_case(t, 1, q, T, 1248.6 + 0.01 * i) for i, t in enumerate(TECHNIQUE_ORDER)]
    assert C.equal_at_low_q(same).verdict == C.PASS
    assert C.low_complexity_gap(ok).verdict == C.PASS  # 4.2 % <= 5 %
    assert C.low_complexity_gap(ok[:1]).verdict == C.NO_DATA


def test_draw_study_uses_a_given_study_object(tree):
    """After --set the runner's Study differs from the file: its cases are the ones drawn."""
    import dataclasses

    from pipeline.study.load import load_study

    studies, out = tree
    st = load_study(str(studies / "fig7.toml"))
    only_2 = dataclasses.replace(st, Q_mbit=(2.0,))
    for f in out.glob("*/*_Q40_*.mcap"):
        f.unlink()  # the file's Q = 40 cases are gone: by name this would miss them
    with pytest.raises(FileNotFoundError, match="study fig7: case general Q=40 Mbit"):
        draw_study("fig7", out, allow_missing=False, studies_dir=studies)
    paths = draw_study(only_2, out, allow_missing=False, studies_dir=studies)
    assert {p.name for p in paths} == {"fig7.png", "fig7.pdf", "convergence.png", "convergence.pdf"}


def test_hard_linked_archives_are_read_once(tree, monkeypatch):
    """The runner hard-links a case shared by studies into each folder: one read."""
    import os

    from pipeline.report import sources

    studies, out = tree
    for s in ("fig3", "fig6"):
        for f in (out / s).glob("*.mcap"):
            f.unlink()
            os.link(out / "fig7" / f.name, f)
    calls = []
    real = sources.read_archive
    monkeypatch.setattr(sources, "read_archive", lambda p: calls.append(p) or real(p))
    store = sources.ArchiveStore(out, studies)
    n = sum(len(store.study(s).cases) for s in ("fig3", "fig6", "fig7"))
    assert n == 24 and len(calls) == 8


def test_a_custom_map_study_draws_its_own_map(tmp_path):
    """A study file of kind "map" other than fig1 is drawn as <study>_fig1 from its own
    scenario (it drew nothing, silently, before)."""
    from pipeline.study.load import load_study

    p = tmp_path / "mymap.toml"
    p.write_text(
        'kind = "map"\nfigure = "fig1"\n[scenario]\nq_U = [[50.0, 50.0]]\n', encoding="utf-8"
    )
    paths = draw_study(load_study(str(p)), tmp_path / "out")
    assert [x.name for x in paths] == ["mymap_fig1.png", "mymap_fig1.pdf"] and _is_png(paths[0])


def test_missing_archives_are_not_counted_as_read(tree):
    """Before: report.md's "N archive files read" counted the missing files too
    (the store caches their FileNotFoundError)."""
    from pipeline.report.sources import ArchiveError, ArchiveStore

    studies, out = tree
    store = ArchiveStore(out, studies)
    present = sorted((out / "fig7").glob("*.mcap"))[0]
    store.read(present)
    for i in range(3):
        with pytest.raises(ArchiveError):
            store.read(out / "fig7" / f"gone_{i}.mcap")
    assert store.n_read == 1


def test_a_deployments_study_run_into_out_without_all_its_archives_is_missing(tmp_path, capsys):
    """Before (a hostile tester's report): with an empty or partly run deployments folder,
    report exited 0 and only report.md said "Left out: ... no verified archive"; like the
    discretization studies, its missing cases are an error unless --allow-missing."""
    from conftest import make_tree

    from pipeline.report import build_report

    studies, out = make_tree(tmp_path)
    assert build_report(out, False, studies) == 0  # the paper's figures alone
    (studies / "dep.toml").write_text(
        'kind = "deployments"\ntechniques = ["low_complexity"]\n[sweep]\nQ_mbit = [10]\n'
        "[deployments]\ncount = 2\nK = 2\nW = 2\n",
        encoding="utf-8",
    )
    (out / "dep").mkdir()  # a folder alone (made by verify or export, say) is not a run
    assert build_report(out, False, studies) == 0
    (out / "dep" / "run.json").write_text("{}")  # a run that ended before any archive
    capsys.readouterr()
    assert build_report(out, False, studies) == 2
    err = capsys.readouterr().err
    assert "study dep: case low_complexity Q=10 Mbit" in err and "2 archive(s) missing" in err
    assert build_report(out, True, studies) == 0
