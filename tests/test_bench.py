"""bench: the side-by-side rows of the two backends (measured figures, never asserted on)."""

from __future__ import annotations

import dataclasses

import pytest

from pipeline import bench
from pipeline.study.schema import Scenario, SolverOptions

SMALL = dataclasses.replace(Scenario(), Delta_max=25.0)  # N = 23


@pytest.mark.parametrize("backend", ["direct", "cvxpy"])
def test_rows_carry_the_backend_and_the_existing_keys(backend):
    row = bench.bench_technique("no_irs", SMALL, 100.0, SolverOptions(backend=backend))
    assert row["backend"] == backend
    for key in (
        "technique",
        "N",
        "K",
        "W",
        "iterations",
        "build_s_median",
        "solve_s_median",
        "iter_s_median",
        "overhead_fraction",
    ):
        assert key in row
    assert row["feasible"] and row["iterations"] >= 1
    # the parts of an iteration never exceed the case's wall time
    assert 0.0 <= row["overhead_fraction"] <= 1.0
    assert row["solve_s_median"] <= row["wall_s"] and row["build_s_first"] <= row["wall_s"]


def test_main_prints_both_backends_side_by_side(monkeypatch, capsys):
    monkeypatch.setattr(bench, "Scenario", lambda: SMALL)
    monkeypatch.setattr(bench, "_print_fast_parts", lambda sc, options: None)
    assert bench.main(as_json=True, techniques=("no_irs",)) == 0
    import json

    rows = json.loads(capsys.readouterr().out)
    assert [(r["technique"], r["backend"]) for r in rows] == [
        ("no_irs", "direct"),
        ("no_irs", "cvxpy"),
    ]
    assert rows[0]["iter_ratio_vs_direct"] == pytest.approx(1.0)
    assert rows[1]["iter_ratio_vs_direct"] == pytest.approx(
        rows[1]["iter_s_median"] / rows[0]["iter_s_median"]
    )
