"""[sweep] axes beyond Q_mbit: any scenario or solver key, validated like the key itself; the
cases are the product of the axes and the techniques; list, figures and the energy table name
the axes (docs/design.md section 1, README "Study files")."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.study.assemble import study_from_dict
from pipeline.study.cases import expand_study
from pipeline.study.load import load_study
from pipeline.study.schema import ConfigError

SRC = "studies/axes.toml"


def _study(sweep, **doc):
    return study_from_dict(
        {"techniques": ["general", "matching"], "sweep": sweep, **doc}, "axes", SRC
    )


def test_cases_are_the_product_of_techniques_and_every_axis():
    st = _study(
        {"Q_mbit": [10, 20], "solver": {"N_headroom": [0, 0.5, 1]}, "scenario": {"M": [100, 300]}}
    )
    assert st.axes == (("solver.N_headroom", (0.0, 0.5, 1.0)), ("scenario.M", (100, 300)))
    cases = expand_study(st)
    assert len(cases) == 2 * 2 * 3 * 2
    assert len({c.case_id for c in cases}) == len(cases)
    for c in cases:  # each case carries its point of the sweep in its own scenario and solver
        point = dict(c.axes)
        assert c.solver.N_headroom == point["solver.N_headroom"]
        assert c.scenario.M == point["scenario.M"]
    # technique-major, then the axes (last fastest), then Q
    assert [(c.technique, c.solver.N_headroom, c.scenario.M, c.Q_mbit) for c in cases[:5]] == [
        ("general", 0.0, 100, 10.0),
        ("general", 0.0, 100, 20.0),
        ("general", 0.0, 300, 10.0),
        ("general", 0.0, 300, 20.0),
        ("general", 0.5, 100, 10.0),
    ]


def test_a_swept_case_is_the_same_case_as_one_set_in_its_table():
    """The id depends on the values, not on which key was swept: a point of a sweep is shared
    with a study that sets the same value (computed once)."""
    swept = {
        c.Q_mbit: c
        for c in expand_study(_study({"Q_mbit": [10], "solver": {"N_headroom": [1]}}))
        if c.technique == "general"
    }
    fixed = {
        c.Q_mbit: c
        for c in expand_study(_study({"Q_mbit": [10]}, solver={"N_headroom": 1.0}))
        if c.technique == "general"
    }
    assert swept[10.0].case_id == fixed[10.0].case_id
    # an integer written for a float key is the same value (and id) as the float
    as_int = _study({"Q_mbit": [10]}, solver={"N_headroom": 1})
    assert as_int.solver.N_headroom == 1.0 and isinstance(as_int.solver.N_headroom, float)


def test_quoted_dotted_keys_are_the_same_axis():
    a = _study({"Q_mbit": [10], "solver.N_headroom": [0.5, 1]})
    b = _study({"Q_mbit": [10], "solver": {"N_headroom": [0.5, 1]}})
    assert a.axes == b.axes and [c.case_id for c in expand_study(a)] == [
        c.case_id for c in expand_study(b)
    ]


@pytest.mark.parametrize(
    "sweep,doc,needles",
    [
        ({"solver": {"N_headroom": [0, -1]}}, {}, ["sweep.solver.N_headroom = -1", ">= 0"]),
        (
            {"solver": {"N_hedroom": [0]}},
            {},
            ["sweep.solver.N_hedroom", "did you mean sweep.solver.N_headroom?"],
        ),
        ({"scenario": {"M": [1.5]}}, {}, ["sweep.scenario.M = 1.5", "an integer"]),
        ({"scenario": {"M": 7}}, {}, ["sweep.scenario.M = 7", "non-empty list"]),
        ({"scenario": {"M": []}}, {}, ["sweep.scenario.M", "non-empty list"]),
        ({"scenario": {"M": [100, 100]}}, {}, ["sweep.scenario.M[1] = 100", "do not repeat"]),
        ({"scenario": {"E_C2": ["papr"]}}, {}, ["sweep.scenario.E_C2 = 'papr'", "paper, exact"]),
        ({"scenario": {"q_U": [[[1, 2, 3]]]}}, {}, ["sweep.scenario.q_U[0]", "2-D point"]),
        ({"foo": [1]}, {}, ["unknown key 'sweep.foo'"]),
        ({"rate": {"points": [3]}}, {}, ["unknown key 'sweep.rate'"]),
        ({"scenario": 5}, {}, ["sweep.scenario = 5", "a table of lists"]),  # not "did you mean"
        (
            {"solver": {"N_headroom": [1]}},
            {"solver": {"N_headroom": 0.5}},
            ["sweep.solver.N_headroom is swept and also set in [solver]"],
        ),
        # every point is checked like a study: the physics and the size limits name the point
        (
            {"scenario": {"H_I": [10, 200]}},
            {},
            ["scenario.H_I = 200", "at sweep.scenario.H_I = 200"],
        ),
        (
            {"scenario": {"Delta_max": [1, 1e-4]}},
            {},
            ["N >=", "at sweep.scenario.Delta_max = 0.0001"],
        ),
        (
            {
                "solver": {"N_headroom": [1.0 * i for i in range(60)]},
                "scenario": {"M": list(range(1, 40))},
            },
            {},
            ["cases exceeds the limit", "60 solver.N_headroom", "39 scenario.M"],
        ),
    ],
)
def test_a_bad_axis_is_one_line_naming_the_key(sweep, doc, needles):
    with pytest.raises(ConfigError) as e:
        _study({"Q_mbit": [10], **sweep}, **doc)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(SRC)
    for n in needles:
        assert n in msg, msg


def test_an_axis_beyond_the_cases_limit_is_refused_before_its_values_are_checked():
    """The duplicate check of an axis's values is quadratic in their number (40,000 values
    took 7 s, a million would take hours): the number of cases is checked first, so an
    over-long axis is refused on its length even when a later value is bad."""
    values = [0.1 + 1e-6 * i for i in range(1000)] + ["bad"]  # 2 x 1 x 1001 > 2,000 cases
    with pytest.raises(ConfigError) as e:
        _study({"Q_mbit": [10], "solver": {"N_headroom": values}})
    msg = str(e.value)
    assert "1001 solver.N_headroom" in msg and "limit of 2,000 cases" in msg, msg
    # within the limit, the same bad value is what is named
    with pytest.raises(ConfigError) as e:
        _study({"Q_mbit": [10], "solver": {"N_headroom": values[-3:]}})
    assert "sweep.solver.N_headroom = 'bad'" in str(e.value), str(e.value)


@pytest.mark.parametrize(
    "doc,needle",
    [
        (
            {"techniques": ["general", "general"], "sweep": {"Q_mbit": [10]}},
            "techniques: 'general' is given twice",
        ),
        (
            {"techniques": ["general"], "sweep": {"Q_mbit": [10, 20, 10.0]}},
            "sweep.Q_mbit[2] = 10.0 is not allowed; expected values that do not repeat",
        ),
    ],
)
def test_repeated_techniques_or_Q_are_refused_like_a_repeated_axis_value(doc, needle):
    """A repeat would be the same case again (one id), run once without a word."""
    with pytest.raises(ConfigError) as e:
        study_from_dict(doc, "axes", SRC)
    assert needle in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_only_sca_studies_sweep_other_keys():
    with pytest.raises(ConfigError, match="only a kind = 'sca' study"):
        study_from_dict(
            {
                "kind": "rate",
                "scenario": {"q_U": [[250.0, 0.0]], "q_I": [[245.0, 0.0]]},
                "sweep": {"scenario": {"M": [100, 200]}},
            },
            "r",
            SRC,
        )


def _write(tmp_path, text):
    p = tmp_path / "axes.toml"
    p.write_text(text)
    return p


STUDY = """title = "axes"
figure = "fig7"
techniques = ["general", "matching"]
[sweep]
Q_mbit = [1, 2.5]
solver.N_headroom = [0.25, 1]
"""


@pytest.mark.parametrize(
    "setting,needle",
    [
        ("sweep.solver.N_headroom=[0, -1]", "sweep.solver.N_headroom = -1"),
        ("sweep.scenario.kapa=[1]", "did you mean sweep.scenario.kappa?"),
        ("sweep.solver.N_headroom.x=[1]", "at most one dot"),
    ],
)
def test_cli_bad_axis_exits_2_and_writes_nothing(tmp_path, setting, needle):
    p = _write(tmp_path, STUDY)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", str(p), "--out", str(out), "--set", setting],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and needle in r.stderr, r.stderr
    assert not out.exists()


def test_set_adds_an_axis(tmp_path):
    p = _write(tmp_path, STUDY)
    st = load_study(str(p), ["sweep.scenario.M=[100, 200]"])
    assert [k for k, _ in st.axes] == ["solver.N_headroom", "scenario.M"]
    assert len(expand_study(st)) == 2 * 2 * 2 * 2


def test_run_list_figure_and_energy_table_name_the_axes(tmp_path, fake_solver, monkeypatch, capsys):
    from pipeline.report.energy import energy_table, markdown_table
    from pipeline.report.listing import list_studies
    from pipeline.report.sources import ArchiveStore
    from pipeline.run.sweep import run_study
    from pipeline.study import load as config

    studies = tmp_path / "studies"
    studies.mkdir()
    p = studies / "axes.toml"
    p.write_text(STUDY)
    st = load_study(str(p))
    out = tmp_path / "out"
    assert run_study(st, out, rerun="off") == 0
    run = json.loads((out / "axes" / "run.json").read_text())
    assert len(run["cases"]) == 8

    monkeypatch.setattr(config, "STUDIES_DIR", studies)
    capsys.readouterr()
    list_studies(out)
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("axes "))
    assert " 8 " in line and "2 techniques x 2 Q_mbit x 2 solver.N_headroom" in line

    data = ArchiveStore(out, studies).study("axes")
    assert not data.missing and len(data.cases) == 8
    df = energy_table(data.cases)
    assert list(df.columns[:3]) == ["technique", "Q_mbit", "solver.N_headroom"]
    assert sorted(df["solver.N_headroom"].unique()) == [0.25, 1.0]
    md = markdown_table(df).splitlines()
    assert md[0].startswith("| solver.N_headroom | Q [Mbit] |")
    assert len(md) == 2 + 4  # header, rule, 2 headroom values x 2 Q

    from pipeline.report.energy import _lines

    labels = [(t, axes) for t, axes, cs, _ in _lines(data.cases)]
    assert ("general", (("solver.N_headroom", 1.0),)) in labels and len(labels) == 4
    from pipeline.report.build import draw_study

    paths = draw_study(st, out, studies_dir=studies)
    assert (out / "figures" / "axes_fig7.png") in [Path(x) for x in paths]


def test_notebook_results_have_a_column_per_axis(tmp_path, fake_solver):
    import pipeline
    from pipeline.run.sweep import run_study

    p = _write(tmp_path, STUDY)
    out = tmp_path / "out"
    assert run_study(load_study(str(p)), out, rerun="off") == 0
    s = pipeline.open_study(str(p), out=out)
    assert list(s.results.columns[2:5]) == ["technique", "Q_mbit", "solver.N_headroom"]
    assert sorted(s.results["solver.N_headroom"]) == [0.25] * 4 + [1.0] * 4
    with pytest.raises(KeyError, match="give a case id"):
        s.case(("general", 1))
    row = s.results.iloc[0]
    assert s.case(row).case_id == row["case_id"]
