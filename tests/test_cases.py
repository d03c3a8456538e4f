"""The cases of a study (pipeline/study/cases.py): techniques x sweep points, content ids."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.study import cases as C
from pipeline.study.assemble import study_from_dict
from pipeline.study.schema import ConfigError


def test_cases_are_techniques_times_sweep_with_content_ids():
    st = demo_study(("matching", "general"), (1.0, 2.5, 4.0))
    cases = C.expand_study(st)
    assert [(c.technique, c.Q_mbit) for c in cases] == [
        ("matching", 1.0),
        ("matching", 2.5),
        ("matching", 4.0),
        ("general", 1.0),
        ("general", 2.5),
        ("general", 4.0),
    ]
    assert np.array_equal(cases[1].Q_vector, [2.5, 2.5, 2.5])  # same Q for all K UEs
    ids = [c.case_id for c in cases]
    assert len(set(ids)) == 6 and all(len(i) == 12 for i in ids)
    assert cases[1].filename == f"matching_Q2.5_{ids[1]}.mcap"
    # stable: same inputs, same id, whatever the study is called or which other cases it has
    again = C.expand_study(demo_study(("general",), (2.5,), name="other"))
    assert again[0].case_id == cases[4].case_id
    # anything that determines the result changes the id
    changed = study_from_dict(
        {"techniques": ["general"], "sweep": {"Q_mbit": [2.5]}, "scenario": {"P_c": 0.05}},
        "x",
        "x.toml",
    )
    assert C.expand_study(changed)[0].case_id != cases[4].case_id
    solver = study_from_dict(
        {"techniques": ["general"], "sweep": {"Q_mbit": [2.5]}, "solver": {"epsilon": 1e-5}},
        "x",
        "x.toml",
    )
    assert C.expand_study(solver)[0].case_id != cases[4].case_id


def test_map_study_has_no_cases(tmp_path):
    st = study_from_dict({"kind": "map", "title": "deployment"}, "fig1", "fig1.toml")
    assert C.expand_study(st) == []
    assert S.run_studies([st], tmp_path, rerun="off") == 0
    assert not (tmp_path / "fig1").exists()  # nothing to archive
    with pytest.raises(
        ConfigError, match=r"fig1.toml: kind = 'map' has no cases; remove 'techniques'"
    ):
        study_from_dict({"kind": "map", "techniques": ["general"]}, "fig1", "fig1.toml")
