"""pipeline.solvers.ratecurve: the Fig. 2 curve (pure)."""

import numpy as np
import pytest

from pipeline.report.fig2 import curve_summary
from pipeline.solvers.ratecurve import rate_curve
from pipeline.study.load import load_study

FIELDS = (
    "uav_x_m",
    "closed_form_mbps",
    "closed_form_exact_moment_mbps",
    "monte_carlo_mbps",
    "monte_carlo_stderr_mbps",
)  # docs/design.md section 3, /rate/curve


@pytest.fixture(scope="module")
def curve():
    return rate_curve(load_study("fig2", ["rate.points=3", "rate.draws=400"]))


def test_fig2_study_geometry():
    s = load_study("fig2")
    assert s.kind == "rate" and s.rate.points >= 51
    assert (s.rate.x_min, s.rate.x_max) == (0.0, 500.0)
    assert s.scenario.q_U == ((250.0, 0.0),) and s.scenario.q_I == ((245.0, 0.0),)


def test_curve_has_the_archive_fields(curve):
    for f in FIELDS:
        assert len(curve[f]) == 3 and all(isinstance(v, float) for v in curve[f])
    assert curve["uav_x_m"] == [0.0, 250.0, 500.0]
    # the rate peaks with the UAV above the UE, symmetric geometry up to the IRS offset
    cf = curve["closed_form_mbps"]
    assert cf[1] > cf[0] and cf[1] > cf[2]
    # the exact E[C^2] is larger than mu_I^2 + 1 (M (1 - mu^2 mu^2) > 1 here): a higher rate
    assert np.all(np.array(curve["closed_form_exact_moment_mbps"]) >= np.array(cf))


def test_curve_is_deterministic(curve):
    again = rate_curve(load_study("fig2", ["rate.points=3", "rate.draws=400"]))
    for f in FIELDS:
        assert again[f] == curve[f]


def test_runner_stores_the_curve_bit_exact_on_mcap(tmp_path, curve):
    # Fig. 2 goes through the runner like every study: one archive on /rate/curve
    from pipeline.run.sweep import run_study
    from pipeline.store import archive as A

    assert (
        run_study(load_study("fig2", ["rate.points=3", "rate.draws=400"]), tmp_path, rerun="off")
        == 0
    )
    (path,) = (tmp_path / "fig2").glob("rate_curve_*.mcap")
    assert not list(tmp_path.glob("fig2/*.partial")) and not list(
        tmp_path.glob("**/*.json.partial")
    )
    back = A.read_archive(path)
    for f in FIELDS:
        assert back.rate_curve[f].tolist() == curve[f]  # repr'd floats: exact


def test_summary(curve):
    s = curve_summary(curve)
    assert 0.0 <= s["max_rel_gap_closed_vs_mc"] < 0.02
    assert s["max_rel_gap_exact_vs_paper_moment"] < 1e-4
