"""pipeline.study: every bad-input case is one clear ConfigError line
naming the file, the key, what was given and what is allowed."""

import dataclasses
import math
from pathlib import Path

import pytest

from pipeline.study.assemble import study_from_dict
from pipeline.study.load import load_study
from pipeline.study.overrides import apply_overrides
from pipeline.study.schema import ConfigError, Scenario

SRC = "studies/test.toml"
RATE = {"kind": "rate", "scenario": {"q_U": [[250.0, 0.0]], "q_I": [[245.0, 0.0]]}}


def _error(doc, *needles):
    """Build a study from ``doc``; it must fail with one line that mentions ``needles``."""
    with pytest.raises(ConfigError) as e:
        study_from_dict(doc, "test", SRC)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(SRC)
    for n in needles:
        assert n in msg, msg
    return msg


def _scenario(**kw):
    return {"kind": "rate", "scenario": dict(RATE["scenario"], **kw)}


def test_defaults_are_the_paper_values():
    s = study_from_dict(RATE, "test", SRC)
    assert s.kind == "rate" and s.scenario.M == 500 and s.scenario.H_A == 100.0
    assert s.scenario.q_U == ((250.0, 0.0),) and isinstance(s.scenario, Scenario)


def test_malformed_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('kind = "rate"\n[scenario\nH_A = 1\n')
    with pytest.raises(ConfigError) as e:
        load_study(str(p))
    assert str(p) in str(e.value) and "malformed TOML" in str(e.value)
    assert "\n" not in str(e.value)


def test_malformed_set_value():
    with pytest.raises(ConfigError, match="not valid TOML"):
        apply_overrides({}, ["scenario.H_A=[1,"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        apply_overrides({}, ["scenario.H_A"])


@pytest.mark.parametrize(
    "doc,suggestion",
    [
        ({"kind": "rate", "scenarios": {}}, "did you mean scenario?"),
        (_scenario(P_C=0.1), "did you mean scenario.P_c?"),
        (_scenario(kapa_U=10.0), "did you mean scenario.kappa_U?"),
        ({"kind": "rate", "rate": {"draw": 10}}, "did you mean rate.draws?"),
    ],
)
def test_unknown_key_suggests_the_closest(doc, suggestion):
    _error(doc, "unknown key", suggestion)


@pytest.mark.parametrize(
    "key,value,allowed",
    [
        ("H_A", "100", "a number"),
        ("H_A", True, "a number"),
        ("M", 500.5, "an integer"),
        ("E_C2", 1, "a string"),
        ("q_U", "here", "a list of 2-D points"),
    ],
)
def test_wrong_type(key, value, allowed):
    _error(_scenario(**{key: value}), f"scenario.{key}", repr(value), allowed)


def test_wrong_type_top_level():
    _error({"kind": 3}, "kind", "a string")
    _error({"kind": "rate", "scenario": 3}, "scenario", "table")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("key", ["H_A", "P_c", "sigma2_dBm_Hz", "kappa"])
def test_nan_and_inf(key, value):
    _error(_scenario(**{key: value}), f"scenario.{key}", "finite")


def test_nan_in_a_point():
    _error(_scenario(q_U=[[math.nan, 0.0]]), "scenario.q_U[0]", "finite")


@pytest.mark.parametrize("key", ["H_A", "Delta_max", "P_c", "B", "M", "V_max"])
@pytest.mark.parametrize("value", [0, -1])
def test_zero_or_negative(key, value):
    _error(_scenario(**{key: value}), f"scenario.{key}", "> 0")


def test_negative_heights():
    _error(_scenario(H_I=-1.0), "scenario.H_I", ">= 0")
    _error(_scenario(H_U=-0.5), "scenario.H_U", ">= 0")


@pytest.mark.parametrize(
    "kw,p",
    [
        ({"a_U": -0.5}, "p_U"),  # 1/(1 - 0.5 e^{-b(theta - a)}) > 1
        ({"a_U": 800.0, "b_U": 1.0}, "p_U"),  # a e^{-b(theta - a)} overflows: p = 0
        ({"a_I": -2.0, "b_I": -0.2}, "p_I"),  # 1 + a e^{...} < 0: p < 0
    ],
)
def test_los_parameters_giving_p_outside_0_1(kw, p):
    _error(_scenario(**kw), p, "(0, 1]")


def test_elevation_angle_range():
    _error(_scenario(theta_U=0.0), "scenario.theta_U", "(0, 90]")
    _error(_scenario(theta_I=95.0), "scenario.theta_I", "(0, 90]")


@pytest.mark.parametrize(
    "key,value",
    [
        ("q_U", [[1.0, 2.0, 3.0]]),
        ("q_U", [1.0, 2.0]),
        ("q_U", [[1.0]]),
        ("q_I", [[1.0, 2.0], [3.0]]),
        ("q_I", [["a", 2.0]]),
    ],
)
def test_coordinates_of_the_wrong_shape(key, value):
    _error(_scenario(**{key: value}), f"scenario.{key}[", "2-D point")


def test_empty_ue_list():
    _error(_scenario(q_U=[]), "scenario.q_U", "non-empty")
    # no IRS at all is allowed (the no-IRS benchmark geometry)
    assert study_from_dict(_scenario(q_I=[]), "t", SRC).scenario.W == 0


@pytest.mark.parametrize("H_I", [100.0, 150.0])
def test_irs_at_or_above_the_uav(H_I):
    _error(_scenario(H_I=H_I), "scenario.H_I", "below the UAV altitude")


@pytest.mark.parametrize("key", ["q_0", "q_F"])
@pytest.mark.parametrize("value", [[1.0], [1.0, 2.0, 3.0], 5.0, [[1.0, 2.0]]])
def test_start_and_end_not_2d(key, value):
    _error(_scenario(**{key: value}), f"scenario.{key}", "2-D point")


def test_unknown_study_lists_the_studies():
    with pytest.raises(ConfigError) as e:
        load_study("no_such_study")
    assert "no_such_study" in str(e.value) and "fig2" in str(e.value)


def test_rate_curve_settings():
    _error({"kind": "rate", "rate": {"x_min": 10.0, "x_max": 5.0}}, "rate.x_max", "> rate.x_min")
    _error({"kind": "rate", "rate": {"draws": 1}}, "rate.draws", ">= 2")


def test_sca_study_needs_techniques_and_sweep():
    _error({"kind": "sca", "techniques": ["general"]}, "techniques", "Q_mbit")
    _error({"techniques": ["genral"], "sweep": {"Q_mbit": [10.0]}}, "did you mean general?")
    _error({"techniques": ["general"], "sweep": {"Q_mbit": [-1.0]}}, "sweep.Q_mbit", "> 0")


def test_overrides_apply_toml_values(tmp_path):
    s = load_study(
        "fig2",
        [
            "scenario.P_c=0.05",
            "scenario.E_C2=exact",
            "rate.points=5",
            "scenario.q_I=[[240, 0], [260, 0]]",
        ],
    )
    assert s.scenario.P_c == 0.05 and s.scenario.E_C2 == "exact" and s.rate.points == 5
    assert s.scenario.q_I == ((240.0, 0.0), (260.0, 0.0))
    p = tmp_path / "mine.toml"
    p.write_text('kind = "rate"\ntitle = "mine"\n')
    assert load_study(str(p)).title == "mine"


def test_matching_without_irs_is_an_input_error():
    """(P7) serves every UE through one IRS: with no IRS there is no matching variable at all
    (the solver would fail mid-sweep), so the study is rejected before anything runs."""
    doc = {
        "techniques": ["matching", "no_irs"],
        "sweep": {"Q_mbit": [10.0]},
        "scenario": {"q_I": []},
    }
    _error(doc, "techniques", "'matching' needs at least one IRS", "scenario.q_I")
    doc["techniques"] = ["general", "no_irs", "low_complexity"]  # these reduce to the direct link
    assert study_from_dict(doc, "t", SRC).scenario.W == 0


# ------------------------------------------------------------------- hostile values, --set

BIG = "1" + "0" * 400  # an integer beyond the float range


@pytest.mark.parametrize(
    "override,key",
    [
        (f"scenario.H_A={BIG}", "scenario.H_A"),
        (f"sweep.Q_mbit=[10, {BIG}]", "sweep.Q_mbit[1]"),
        (f"sweep.Q_mbit={BIG}", "sweep.Q_mbit[0]"),
        (f"scenario.q_U=[[{BIG}, 0]]", "scenario.q_U[0]"),
        (f"scenario.M={BIG}", "scenario.M"),
    ],
)
def test_integer_beyond_the_float_range(override, key):
    with pytest.raises(ConfigError) as e:
        load_study("fig7", [override])
    msg = str(e.value)
    assert key in msg and "float range" in msg and "(401 digits)" in msg and len(msg) < 300


def test_integer_beyond_python_conversion_limit():
    with pytest.raises(ConfigError, match="scenario.H_A.*not usable.*4300 digits"):
        load_study("fig7", ["scenario.H_A=1" + "0" * 5000])


def test_study_file_with_an_integer_beyond_python_conversion_limit(tmp_path):
    p = tmp_path / "huge.toml"
    p.write_text('kind = "rate"\n[scenario]\nM = 1' + "0" * 5000 + "\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_study(str(p))


@pytest.mark.parametrize(
    "value", ["0.1\nscenario.M=-5", "0.1\n[solver]\nepsilon = 1", "0.1 # a comment\nM = 3"]
)
def test_text_after_a_set_value_is_an_error(value):
    with pytest.raises(ConfigError, match="one TOML value"):
        apply_overrides({}, [f"scenario.P_c={value}"])
    # a value over several lines is still one value
    assert apply_overrides({}, ["sweep.Q_mbit=[1,\n2]"])["sweep"]["Q_mbit"] == [1, 2]


def test_set_table_merges_key_by_key():
    ref = "tests/reference/study.toml"
    base = load_study(ref)
    s = load_study(ref, ["scenario={M=100}", "solver={epsilon=1e-5}"])
    assert s.scenario.M == 100 and s.solver.epsilon == 1e-5
    assert base.scenario.M == 500 and base.scenario.Delta_max == 2.0
    assert dataclasses.replace(s.scenario, M=500) == base.scenario  # only M changed
    assert dataclasses.replace(s.solver, epsilon=base.solver.epsilon) == base.solver
    assert base.scenario.q_U != Scenario().q_U  # so a replaced table would show
    # every merged key is validated as usual
    with pytest.raises(ConfigError, match=r"scenario\.M = -1 .*> 0"):
        load_study(ref, ["scenario={M=-1}"])
    with pytest.raises(ConfigError, match="did you mean scenario.kappa"):
        load_study(ref, ["scenario={kapa=1}"])


def test_figure_must_be_one_the_report_draws():
    sca = {"techniques": ["general"], "sweep": {"Q_mbit": [10.0]}}
    _error(dict(sca, figure="fig99"), "figure = 'fig99'", "fig7", "convergence")
    _error(dict(sca, figure="fig2"), "figure = 'fig2'", "kind = 'rate'")
    _error(dict(RATE, figure="fig7"), "figure = 'fig7'", "kind = 'sca'")
    assert study_from_dict(dict(sca, figure="fig7"), "t", SRC).figure == "fig7"
    assert study_from_dict(sca, "t", SRC).figure == ""  # no figure (the reference study)


# --------------------------------------------------------------- physics and problem size


@pytest.mark.parametrize(
    "overrides,key,needle",
    [
        (["scenario.H_A=1e308"], "scenario.H_A = 1e+308", "rates"),
        (["scenario.P_c=1e300"], "scenario.P_c = 1e+300", "link gains"),
        (["scenario.M=1e200"], "scenario.M = ", "link gains"),
        (["scenario.beta_0=1e-300"], "scenario.beta_0 = 1e-300", "link gain"),
        (["scenario.sigma2_dBm_Hz=4000"], "scenario.sigma2_dBm_Hz = 4000", "noise power"),
        (["scenario.sigma2_dBm_Hz=-4000"], "scenario.sigma2_dBm_Hz = -4000", ""),
        # finite but absurd: Algorithm 2 reported "converged, E = 8.6e33 J" before the rate floor
        (["scenario.sigma2_dBm_Hz=200"], "scenario.sigma2_dBm_Hz = 200", "below 1 bit/s"),
        (["scenario.P_c=1e-30"], "scenario.P_c = 1e-30", "below 1 bit/s"),
        (["scenario.alpha_U=1000"], "scenario.alpha_U = 1000", "direct-link rate of UE 0"),
        (["scenario.V_max=1e200"], "scenario.V_max = 1e+200", "flight power"),
        (["scenario.V_max=0.3"], "scenario.V_max = 0.3", "V_e"),
        (["scenario.U_tip=1e-160"], "scenario.U_tip", "flight power"),
        # an IRS at a UE's position and height: the IRS-UE distance is 0 (NaN energies before)
        (
            ["scenario.H_I=0", "scenario.q_I=[[90, 60]]"],
            "scenario.H_I = 0",
            "IRS 0 at (90.0, 60.0) and UE 2 at (90.0, 60.0)",
        ),
    ],
)
def test_degenerate_physics_names_the_value(overrides, key, needle):
    with pytest.raises(ConfigError) as e:
        load_study("fig7", overrides)
    msg = str(e.value)
    assert "\n" not in msg and key in msg and needle in msg, msg
    assert "finite and > 0" in msg


def test_the_irs_may_share_a_ue_position_at_another_height():
    s = load_study("fig7", ["scenario.q_I=[[90, 60]]"])  # H_I = 20 m above the UE
    assert s.scenario.q_I == ((90.0, 60.0),)


@pytest.mark.parametrize(
    "overrides,needles",
    [
        (["scenario.Delta_max=1e-4"], ["scenario.Delta_max = 0.0001", "N >= 1,767,779", "20,000"]),
        (
            ["scenario.q_U=[[1e5,1e5]]"],
            ["scenario.q_U = [[100000.0, 100000.0]]", "(estimate)", "limit of 20,000"],
        ),
        (["solver.N_hover=30000"], ["solver.N_hover = 30000", "N >="]),
        (["solver.tsp_heuristic_above=26"], ["solver.tsp_heuristic_above = 26", "at most 14"]),
        (
            ["scenario.q_I=" + str([[i, i] for i in range(20)])],
            [
                "scenario.q_I = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], ... (20 items)]",
                "'general'",
                "GiB (estimate)",
                "4.0 GiB",
            ],
        ),
        (
            ["scenario.q_U=" + str([[i % 100, i // 100] for i in range(200)])],
            ["K = 200 UEs", "cones (estimate)", "1,000,000"],
        ),
    ],
)
def test_problem_size_beyond_the_limits(overrides, needles):
    with pytest.raises(ConfigError) as e:
        load_study("fig7", overrides)
    msg = str(e.value)
    assert "\n" not in msg and ("README, Limits" in msg or "at most" in msg)
    for n in needles:
        assert n in msg, msg


def test_monte_carlo_beyond_the_limits():
    with pytest.raises(ConfigError, match=r"scenario.M = 100000000.*GiB per position"):
        load_study("fig2", ["scenario.M=100000000"])
    with pytest.raises(ConfigError, match=r"rate.points = 100000.*amplitudes"):
        load_study("fig2", ["rate.points=100000"])


def test_sizes_within_the_limits_load():
    assert load_study("fig7", ["solver.N_headroom=1.0"]).solver.N_headroom == 1.0
    assert load_study("fig7", ["scenario.Delta_max=0.05"]).scenario.Delta_max == 0.05
    assert load_study("fig7", ["solver.tsp_heuristic_above=14"]).solver.tsp_heuristic_above == 14


def test_values_nested_thousands_deep_are_one_error(tmp_path):
    """A RecursionError of the TOML parser is bad input, not a traceback: in a --set value and
    in a study file."""
    deep = "[" * 3000 + "]" * 3000
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_study(
            str(Path(__file__).parent / "reference" / "study.toml"), [f"sweep.Q_mbit={deep}"]
        )
    p = tmp_path / "deep.toml"
    p.write_text(f"techniques = {'[' * 5000}{']' * 5000}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_study(str(p))
