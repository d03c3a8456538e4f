"""solver.discretization = "converged" end to end: each refinement in the archive (N per
iterate), in the Rerun view on one timeline, the outcome in run.json; archives written
before these fields read as unrefined (docs/design.md sections 3-5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.run import live as L
from pipeline.run.sweep import run_study
from pipeline.store import archive as A
from pipeline.study.assemble import study_from_dict
from pipeline.study.outcomes import REFINED, judge_result

# the reduced scenario of tests/solvers/test_refine.py: general at Q = 120 Mbit with
# N_headroom = 0 refines once (N = 55 -> 83); N_max = 60 stops it before
SMALL = {
    "q_0": [0.0, 0.0],
    "q_F": [40.0, 40.0],
    "q_U": [[10.0, 30.0], [30.0, 10.0]],
    "q_I": [[12.0, 33.0], [33.0, 8.0]],
    "Delta_max": 2.0,
}


def _study(name="disc", **sweep):
    return study_from_dict(
        {
            "techniques": ["general"],
            "sweep": {"Q_mbit": [120.0], **sweep},
            "scenario": SMALL,
            "solver": {"N_headroom": 0.0, "max_iterations": 60},
        },
        name,
        f"{name}.toml",
    )


def test_refinements_are_archived_viewed_and_judged(tmp_path):
    st = _study(solver={"discretization": ["paper", "converged"], "N_max": [60, 2500]})
    out = tmp_path / "out"
    assert run_study(st, out, rerun="save") == 1  # the N_max = 60 point is not converged
    run = json.loads((out / "disc" / "run.json").read_text())
    outcomes = sorted(c["outcome"] for c in run["cases"])
    # paper x (60, 2500) are one case (N_max does not determine a paper result)
    assert len({c["case_id"] for c in run["cases"]}) == 3
    assert outcomes.count("not_discretization_converged") == 1
    assert outcomes.count("converged") == len(outcomes) - 1

    by_id = {}
    for p in (out / "disc").glob("*.mcap"):
        arch = A.read_archive(p)
        by_id[arch.case["solver"]["discretization"], arch.case["solver"]["N_max"]] = (p, arch)
    p, arch = by_id["converged", 2500]
    its = arch.records
    assert arch.result.refinements == 1 and arch.result.discretization_converged is True
    assert [i.N for i in its if i.solver_status == REFINED] == [83]
    assert list(arch.iterates["N"].unique()) == [55, 83]
    assert list(arch.iterates["refinement"].unique()) == [0, 1]
    assert judge_result(arch.result).ok
    # the Rerun recording: one timeline through both N, with N logged at every iterate
    s = L.rrd_summary(p.with_suffix(".rrd"))
    assert s["/metrics/N"] == s["/metrics/energy"] == list(range(len(its)))
    _, stopped = by_id["converged", 60]
    assert stopped.result.discretization_converged is False
    assert judge_result(stopped.result).outcome == "not_discretization_converged"


def test_archives_without_the_refinement_fields_read_as_unrefined():
    """The committed reference archives predate N, refinement and discretization_converged."""
    ref = Path(__file__).parent / "reference" / "archives" / "study"
    arch = A.read_archive(next(ref.glob("matching_*.mcap")))
    assert all(i.refinement == 0 for i in arch.records)
    assert list(arch.iterates["N"]) == [np.asarray(i.T_s).shape[0] for i in arch.records]
    assert arch.result.refinements == 0 and arch.result.discretization_converged is None
    assert judge_result(arch.result).ok


def test_bad_discretization_settings_are_one_line_naming_the_key():
    import pytest

    from pipeline.study.schema import ConfigError

    for solver, needle in (
        ({"discretization": "fine"}, "solver.discretization = 'fine'"),
        ({"discretization": "converged", "N_max": 30000}, "solver.N_max = 30,000 is not allowed"),
        ({"N_max": 0}, "solver.N_max = 0"),
    ):
        with pytest.raises(ConfigError) as e:
            study_from_dict(
                {"techniques": ["general"], "sweep": {"Q_mbit": [10.0]}, "solver": solver},
                "x",
                "x.toml",
            )
        assert "\n" not in str(e.value) and needle in str(e.value), str(e.value)
    # the paper's discretization does not read N_max: it is not part of the case id
    from pipeline.study.cases import expand_study

    ids = [
        expand_study(
            study_from_dict(
                {"techniques": ["general"], "sweep": {"Q_mbit": [10.0]}, "solver": s}, "x", "x.toml"
            )
        )[0].case_id
        for s in ({}, {"N_max": 100}, {"discretization": "converged"})
    ]
    assert ids[0] == ids[1] != ids[2]


def test_a_swept_N_max_without_the_converged_discretization_is_bad_input():
    """Every N_max of a paper-discretization study is one case (N_max is not in its id):
    the sweep would silently run one case, so it is refused, naming the key."""
    import pytest

    from pipeline.study.cases import expand_study
    from pipeline.study.schema import ConfigError

    with pytest.raises(ConfigError) as e:
        _study(solver={"N_max": [100, 200]})
    msg = str(e.value)
    assert "sweep.solver.N_max" in msg and "discretization" in msg and "\n" not in msg
    # with the converged discretization at some point of the sweep, every N_max counts there
    st = _study(solver={"discretization": ["paper", "converged"], "N_max": [100, 200]})
    assert len({c.case_id for c in expand_study(st)}) == 3
