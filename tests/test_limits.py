"""pipeline.study.limits: the problem-size estimates agree with what the solvers build, and the
limits admit every study of the project with margin."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.solvers import problems
from pipeline.solvers.initial import initial_point
from pipeline.solvers.sca import tighten
from pipeline.study import limits as L
from pipeline.study.load import STUDIES_DIR, load_study
from pipeline.study.schema import Scenario, SolverOptions

REFERENCE = Path(__file__).resolve().parent / "reference" / "study.toml"
STUDIES = sorted(STUDIES_DIR.glob("*.toml")) + [REFERENCE]


@pytest.mark.parametrize(
    "technique,q_I", [("matching", None), ("general", None), ("no_irs", None), ("general", ())]
)
def test_conic_size_counts_what_the_solver_builds(technique, q_I):
    sc = dataclasses.replace(Scenario(), Delta_max=10.0)
    if q_I is not None:
        sc = dataclasses.replace(sc, q_I=q_I)
    gains = link_gains(sc)
    if technique == "no_irs":
        gains = gains.without_irs()
    Q = np.full(sc.K, 20.0)
    st = tighten(sc, technique, gains, initial_point(sc, technique, Q, SolverOptions(), gains))
    sub = problems.build(sc, technique, Q, st.lin)
    N = st.point.T.shape[0]
    size = L.conic_size(N, sc.K, sc.W, technique)
    assert (size.variables, size.rows, size.cones, size.nnz) == (
        sub.A.shape[1],
        sub.A.shape[0],
        len(sub.cones),
        sub.A.nnz,
    )


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("headroom,hover", [(0.25, 4), (1.0, 1), (0.0, 7)])
def test_segment_estimate_is_an_upper_bound_of_the_initial_path(seed, headroom, hover):
    rng = np.random.default_rng(seed)
    K = int(rng.integers(1, 13))  # up to 12 UEs: both the exact and the heuristic TSP
    sc = dataclasses.replace(
        Scenario(),
        q_U=tuple(map(tuple, rng.uniform(0, 100, (K, 2)))),
        Delta_max=float(rng.uniform(0.5, 5.0)),
    )
    opt = SolverOptions(N_headroom=headroom, N_hover=hover)
    N = initial_point(sc, "no_irs", np.full(K, 1.0), opt, link_gains(sc).without_irs()).T.shape[0]
    assert L.segments_lower_bound(sc, opt) <= N <= L.segments_bound(sc, opt)


def test_default_scenario_estimate():
    """The paper's scale: N = 328; the estimate (nearest-neighbour order) is within 20 %."""
    est = L.segments_bound(Scenario(), SolverOptions())
    assert 328 <= est <= 1.2 * 328


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_every_study_is_far_within_the_limits(path):
    """Tenfold margin on every limit, also with twice the default segment headroom."""
    st = load_study(str(path))
    if st.kind == "map":  # nothing is solved
        return
    if st.kind == "rate":
        assert 10 * L.monte_carlo_bytes(st.scenario, st.rate.draws) <= L.MEMORY_MAX
        assert 10 * st.rate.points * st.rate.draws * st.scenario.M <= L.MC_WORK_MAX
        return
    for opt in (st.solver, dataclasses.replace(st.solver, N_headroom=1.0)):
        assert opt.tsp_heuristic_above <= L.TSP_EXACT_MAX
        N = L.segments_bound(st.scenario, opt)
        assert 10 * N <= L.N_MAX
        for t in st.techniques:
            assert 10 * L.conic_size(N, st.scenario.K, st.scenario.W, t).cones <= L.CONES_MAX
            assert 10 * L.memory_bytes(N, st.scenario.K, st.scenario.W, t) <= L.MEMORY_MAX


@pytest.mark.parametrize(
    "overrides",
    [
        ["solver.N_headroom=1e308"],
        ["scenario.Delta_max=1e-308"],
        ["scenario.q_0=[-1e308, 0]", "scenario.q_F=[1e308, 0]"],
        ["scenario.q_0=[1e300, 1e300]"],
    ],
)
def test_overflowing_path_estimates_are_one_line(overrides, tmp_path, capsys):
    """The segment estimate of a path whose length or count overflows a float is "more than
    any limit", not an OverflowError traceback."""
    from pipeline.cli import main

    args = [a for o in overrides for a in ("--set", o)]
    assert main(["run", "tests/reference/study.toml", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "segments" in err[0] and "exceeds the limit" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "text,needle",
    [
        (
            'techniques = ["general"]\n[sweep]\nQ_mbit = [2]\n[scenario]\nDelta_max = 1e308\n',
            "scenario.Delta_max = 1e+308 m is not allowed",
        ),
        (
            'kind = "rate"\n[rate]\npoints = 1000000000\ndraws = 2\n[scenario]\nq_I = []\nM = 1\n',
            "rate.points = 1,000,000,000 is not allowed",
        ),
        (
            'kind = "rate"\n[rate]\nx_min = -1.7e308\nx_max = 1.7e308\npoints = 2\ndraws = 2\n',
            "rate.x_min = -1.7e+308, rate.x_max = 1.7e+308 is not allowed",
        ),
        (
            'techniques = ["general"]\n[sweep]\nQ_mbit = [2]\n[solver]\ncoarse_to_fine = 17\n',
            "solver.coarse_to_fine = 17 is not allowed; expected at most 16",
        ),
        (
            'kind = "deployments"\ntechniques = ["general"]\n[sweep]\nQ_mbit = [2]\n'
            "[deployments]\ncount = 1\nK = 1\nW = 1\n[solver]\ncoarse_to_fine = 1000\n",
            "solver.coarse_to_fine = 1000 is not allowed; expected at most 16",
        ),
    ],
)
def test_lengths_and_positions_beyond_the_limits(tmp_path, text, needle):
    """Values that passed the size estimate and then failed in Clarabel (Delta_max = 1e308) or
    exhausted memory (a billion Fig. 2 positions) are refused at load."""
    from pipeline.study.schema import ConfigError

    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=needle.replace("+", r"\+").replace(".", r"\.")):
        load_study(str(p))


def test_ues_and_irss_are_bounded_for_every_technique():
    """Before: the cone limit bounded W only for general and matching; low
    complexity and no IRS took any W, and the physics checks at load cost O(W^2) (5,000 IRSs:
    95 s and 2 GB before any case)."""
    from pipeline.study.assemble import study_from_dict
    from pipeline.study.schema import ConfigError

    irs = [[float(i % 100), float(i // 100)] for i in range(L.IRS_MAX + 1)]
    doc = {
        "techniques": ["low_complexity", "no_irs"],
        "sweep": {"Q_mbit": [10]},
        "scenario": {"q_I": irs},
    }
    with pytest.raises(
        ConfigError, match="scenario.q_I: 201 IRSs is not allowed; expected at most 200"
    ):
        study_from_dict(doc, "s", "s.toml")
    # and for every kind of study: a map (Fig. 1) drew 6,000 IRSs after 27 s and 2.85 GB
    with pytest.raises(ConfigError, match="scenario.q_I: 201 IRSs is not allowed"):
        study_from_dict({"kind": "map", "scenario": {"q_I": irs}}, "m", "m.toml")
