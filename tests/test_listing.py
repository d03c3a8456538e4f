"""``python -m pipeline list`` (pipeline/report/listing.py): every study, its cases and how
many are archived."""

from __future__ import annotations

import pytest

from pipeline.report.listing import list_studies
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.study.schema import ConfigError


def test_list_studies(tmp_path, fake_solver, monkeypatch, capsys):
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "demo.toml").write_text(
        'techniques = ["matching", "general"]\n[sweep]\nQ_mbit = [1.0, 2.5]\n'
    )
    (studies / "bad.toml").write_text('techniques = ["nope"]\n')
    import pipeline.study.load as C

    monkeypatch.setattr(C, "STUDIES_DIR", studies)
    out = tmp_path / "out"
    S.run_study(demo_study(("matching",), (1.0,)), out, rerun="off")
    capsys.readouterr()
    assert list_studies(out) == 2  # the bad study file is reported
    cap = capsys.readouterr()
    row = [l for l in cap.out.splitlines() if l.startswith("demo")][0].split()
    assert row[:5] == ["demo", "sca", "4", "1", "0"]
    col = cap.out.splitlines()[0].split().index("outcomes")
    assert row[col : col + 2] == ["1", "converged"]  # outcomes of its archived cases
    assert "unknown technique 'nope'" in cap.err


def test_list_shows_a_study_run_by_path_from_its_file(tmp_path, fake_solver, capsys):
    """Before: a study run from a file outside the bundled studies was listed with kind
    '?', no case count and '(no study file)'; run.json names its file, which list reads."""
    from pipeline.study.load import load_study

    f = tmp_path / "mine.toml"
    f.write_text('title = "my study"\ntechniques = ["matching"]\n[sweep]\nQ_mbit = [1.0, 2.0]\n')
    out = tmp_path / "out"
    assert S.run_study(load_study(str(f)), out, rerun="off") == 0
    (out / "mine" / next((out / "mine").glob("*.mcap")).name).unlink()
    capsys.readouterr()
    list_studies(out)
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("mine ")]
    assert row.split()[:5] == ["mine", "sca", "2", "1", "0"] and row.endswith("my study")
    f.unlink()  # the file gone: the kind from run.json, and the file named
    list_studies(out)
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("mine ")]
    assert row.split()[:3] == ["mine", "sca", "-"] and f"(study file {f} not found)" in row


def test_list_sees_a_rate_study_whose_curve_cannot_be_computed(tmp_path, monkeypatch, capsys):
    """Before: a rate study's LoS probabilities along the curve were checked only when it was
    run, so `list` showed a study that every run refused."""
    import pipeline.study.load as L

    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "curve.toml").write_text(
        'kind = "rate"\n[scenario]\nq_U = [[250.0, 0.0]]\nq_I = [[245.0, 0.0]]\n'
        "a_I = 10.0\nb_I = -10.0\n"
    )
    monkeypatch.setattr(L, "STUDIES_DIR", studies)
    with pytest.raises(ConfigError, match="geometric LoS probabilities outside"):
        L.load_study("curve")
    assert list_studies(tmp_path / "out") == 2
    assert "along the curve" in capsys.readouterr().err
