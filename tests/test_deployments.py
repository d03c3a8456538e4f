"""kind = "deployments": validation, the draw of each deployment, its cases, and the report
section and figures drawn from its archives (fake stage: the numbers are set by the test)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.report import deployment_savings as D
from pipeline.run import sweep as S
from pipeline.run.synthetic import fake_stage
from pipeline.study import cases as C
from pipeline.study.assemble import study_from_dict
from pipeline.study.deployments import positions
from pipeline.study.limits import DEPLOYMENTS_MAX
from pipeline.study.load import load_study
from pipeline.study.schema import ConfigError, Deployments
from pipeline.study.stage import Result


def _doc(**dep):
    d = {
        "count": 3,
        "seed": 7,
        "K": 2,
        "W": 2,
        "area_m": [100, 80],
        "placement": "near_ue",
        "near_ue_radius_m": 10,
    }
    d.update(dep)
    return {
        "kind": "deployments",
        "techniques": ["general", "matching", "no_irs", "low_complexity"],
        "sweep": {"Q_mbit": [5, 20]},
        "deployments": d,
    }


def _study(name="dep", **dep):
    return study_from_dict(_doc(**dep), name, f"{name}.toml")


def test_the_shipped_study_is_the_issue_s():
    st = load_study("deployments")
    d = st.deployments
    assert (st.kind, d.count, d.seed, d.K, d.W, d.area_m, d.placement, d.near_ue_radius_m) == (
        "deployments",
        20,
        1,
        3,
        4,
        (100.0, 100.0),
        "near_ue",
        15.0,
    )
    assert st.techniques == ("general", "matching", "no_irs", "low_complexity")
    assert st.Q_mbit == (100.0, 300.0)
    assert len(C.expand_study(st)) == 20 * 4 * 2


def test_deployment_i_depends_on_seed_and_i_only_and_lies_in_the_area():
    small, big = _study(count=3), _study(count=9)
    a, b = C.expand_study(small), C.expand_study(big)
    assert [c.case_id for c in a] == [
        c.case_id for c in b[: len(a)]
    ]  # more deployments: same first
    for i in range(9):
        q_U, q_I = positions(big.deployments, i)
        r = np.random.default_rng([7, i])  # the documented generator, first draws = the UEs
        assert np.array_equal(q_U, r.uniform(0, 1, size=(2, 2)) * [100, 80])
        assert np.all((q_I >= 0) & (q_I <= [100, 80]))
        # near_ue: each IRS within the radius of some UE
        assert np.all(np.min(np.linalg.norm(q_I[:, None] - q_U[None], axis=2), axis=1) <= 10 + 1e-9)
    other_seed = C.expand_study(_study(count=3, seed=8))
    assert not {c.case_id for c in a} & {c.case_id for c in other_seed}
    uni = positions(Deployments(W=50, placement="uniform", area_m=(100.0, 80.0)), 0)[1]
    assert np.all((uni >= 0) & (uni <= [100, 80])) and np.ptp(uni[:, 0]) > 50  # spread out
    ids = [c.case_id for c in a]
    assert len(set(ids)) == len(ids) == 3 * 4 * 2
    assert [c.deployment for c in a[:8]] == [0] * 8 and a[0].meta()["deployment"] == 0


@pytest.mark.parametrize(
    "change,needle",
    [
        (dict(count=0), "deployments.count = 0"),
        (dict(count=DEPLOYMENTS_MAX + 1), "an integer from 1 to"),
        (dict(K=0), "deployments.K = 0"),
        (dict(W=-1), "deployments.W = -1"),
        (dict(area_m=[100]), "deployments.area_m"),
        (dict(area_m=[100, -5]), "two numbers > 0"),
        (dict(area_m=[1e300, 100]), "two numbers > 0"),
        (dict(placement="grid"), "one of near_ue, uniform"),
        (dict(near_ue_radius_m=0), "deployments.near_ue_radius_m = 0"),
        (dict(W=0), "'matching' needs at least one IRS"),
        (dict(K=200, W=4), "deployment 0"),  # beyond the problem-size limits: named per deployment
        # from the numbers alone, before any layout is drawn
        (dict(K=3000), "deployments.K: 3,000 UEs is not allowed; expected at most 200"),
        (dict(K=10**26), "deployments.K: an overflowing number of UEs is not allowed"),
        (dict(W=100_000), "deployments.W: 100,000 IRSs is not allowed; expected at most 200"),
        (
            dict(count=1000),
            "4 techniques x 2 Q_mbit x 1000 deployments.count = 8,000 cases "
            "exceeds the limit of 2,000",
        ),
        # what to change: a deployments study has no sweep axis to shorten
        (dict(count=1000), "; lower deployments.count, or use fewer techniques or Q values$"),
        (dict(colour=1), "unknown key 'deployments.colour'"),
    ],
)
def test_bad_deployments_are_one_clear_error(change, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
        _study(**change)


def test_positions_are_drawn_not_given_and_the_table_needs_its_kind():
    doc = _doc()
    doc["scenario"] = {"q_U": [[1, 2]]}
    with pytest.raises(ConfigError, match="scenario.q_U is drawn per deployment"):
        study_from_dict(doc, "dep", "dep.toml")
    doc = _doc()
    del doc["deployments"]
    with pytest.raises(ConfigError, match=r"needs a \[deployments\] table"):
        study_from_dict(doc, "dep", "dep.toml")
    with pytest.raises(ConfigError, match=r"\[deployments\] needs kind"):
        study_from_dict(
            {"techniques": ["general"], "sweep": {"Q_mbit": [1]}, "deployments": {"count": 2}},
            "x",
            "x.toml",
        )


#: E_tot the test's stage reports [J]: general < matching < no IRS, low complexity above
#: matching; at deployment 1 matching is made worse than no IRS (the ordering fails there),
#: and general at deployment 2, Q = 20 does not converge
FACTOR = {"general": 0.90, "matching": 0.95, "no_irs": 1.00, "low_complexity": 0.97}


def _stage_for(study):
    from pipeline.study.deployments import scenarios

    first_ue = {sc.q_U[0]: i for i, sc in enumerate(scenarios(study))}

    def stage(technique, sc, Q, options):
        d = first_ue[sc.q_U[0]]
        for r in fake_stage(technique, sc, Q, options):
            if isinstance(r, Result):
                f = FACTOR[technique] * (1.0 + 0.1 * d)
                if d == 1 and technique == "matching":
                    f = 1.05 * (1.0 + 0.1 * d)
                r = dataclasses.replace(
                    r,
                    energy_j=1000.0 * f * float(Q[0]),
                    converged=not (d == 2 and technique == "general" and float(Q[0]) == 20.0),
                )
            yield r

    return stage


def test_report_section_and_figures_from_the_archives(tmp_path, fake_solver):
    study = _study()
    fake_solver(_stage_for(study))
    assert S.run_study(study, tmp_path, rerun="off") == 1  # one case did not converge
    de = D.load(study, tmp_path)
    assert sorted(de.techniques) == ["general", "low_complexity", "matching", "no_irs"]
    s = de.saving("general", 5.0)
    assert s == pytest.approx({d: 0.10 for d in range(3)})  # (E_no - E_t) / E_no
    assert sorted(de.saving("general", 20.0)) == [0, 1]  # deployment 2 left out, not averaged
    assert de.saving("matching", 5.0)[1] == pytest.approx(-0.05)
    assert de.gap(5.0)[0] == pytest.approx(0.97 / 0.95 - 1)
    holds, fails, unjudged = de.ordering(20.0)
    assert (holds, fails, unjudged) == ([0], [1], [2])
    paths = D.draw(de, tmp_path)
    assert sorted(p.name for p in paths) == [
        "dep_lc_gap.pdf",
        "dep_lc_gap.png",
        "dep_savings.pdf",
        "dep_savings.png",
    ]
    assert all(p.stat().st_size > 1000 for p in paths)
    text = "\n".join(D.section(de, paths, tmp_path))
    assert "| general | 20 | 2 | 1 | 10.00 | 10.00 | 10.00 |" in text
    assert (
        "holds in 1 of 2 deployments (50 %); 1 not judged (1 with a case that did not "
        "converge, 0 with a case not archived)"
    ) in text
    bad = [c for c in C.expand_study(study) if c.deployment == 1 and c.Q_mbit == 20.0]
    lines = [l for l in text.splitlines() if "fails at deployment 1" in l]
    assert len(lines) == 2  # at both Q, naming the three cases of that deployment and Q
    assert any(all(c.case_id in l for c in bad if c.technique != "low_complexity") for l in lines)
    assert "deployment 2, general Q = 20: not converged" in text


@pytest.mark.parametrize(
    "solver,techniques,needle",
    [
        ({"no_fly": [[50, 50, 10]]}, ["low_complexity"], "no zone with solver.backend = 'direct'"),
        (
            {"backend": "cvxpy", "no_fly": [[50, 50, 10]]},
            ["low_complexity"],
            "'low_complexity' (Algorithm 2) ignores solver.no_fly",
        ),
        ({"backend": "cvxpy", "no_fly": [[1, 1, 5]]}, ["general"], "from scenario.q_0"),
    ],
)
def test_no_fly_zones_of_a_deployments_study_are_checked_like_an_sca_study(
    solver, techniques, needle
):
    """Before: a deployments study returned before check_no_fly, so a
    low-complexity path through a zone was archived as feasible and converged."""
    doc = dict(_doc(), techniques=techniques, solver=solver)
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        study_from_dict(doc, "dep", "dep.toml")


@pytest.mark.parametrize(
    "techniques,drawn",
    [
        (["low_complexity"], []),
        (["no_irs"], []),
        (["general", "no_irs"], ["dep_savings.pdf", "dep_savings.png"]),
        (["matching", "low_complexity"], ["dep_lc_gap.pdf", "dep_lc_gap.png"]),
    ],
)
def test_figures_of_a_study_without_the_techniques_they_compare(tmp_path, techniques, drawn):
    """Before: a deployments study of low complexity (or no IRS) only, or no
    archive at all (report --allow-missing), crashed in the savings figure (a legend of no
    entries); a figure that needs a technique the study lacks is not drawn."""
    de = D.DeploymentEnergies("dep", techniques, [5.0, 20.0], 3)  # no converged case
    assert sorted(p.name for p in D.draw(de, tmp_path)) == drawn
    text = "\n".join(D.section(de, [], tmp_path))
    assert "3 deployments" in text
    # none of these studies has all three of general, matching, no IRS ("0 of 0" before)
    assert "general <= matching <= no IRS not judged: the study has no " in text
    # without no IRS there is no saving: said so, not a table of cases "left out"
    no_savings = "Savings against no IRS not computed: the study has no no_irs cases" in text
    assert no_savings == ("no_irs" not in techniques)
    assert ("| Technique | Q [Mbit] | deployments | left out |" in text) == (not no_savings)


def test_a_near_ue_radius_far_larger_than_the_area_still_draws_inside_it():
    """Before: radius 1e6 m in a 1 m x 1 m area: the disc draws almost never land
    in the area, and the draw raised RuntimeError (exit 1); it now draws in the part of the
    disc inside the area."""
    dep = Deployments(
        count=3, seed=1, K=2, W=3, area_m=(1.0, 1.0), placement="near_ue", near_ue_radius_m=1e6
    )
    for i in range(dep.count):
        q_U, q_I = positions(dep, i)
        assert np.all((q_I >= 0.0) & (q_I <= 1.0)) and q_I.shape == (3, 2)
    study = _study(area_m=[1, 1], near_ue_radius_m=1e6)
    assert len(C.expand_study(study)) == 3 * 4 * 2


def test_a_partly_run_study_says_its_cases_are_missing_not_absent():
    """A second hostile pass: with only some archives there, the section said "the study has
    no no_irs cases (add "no_irs" to its techniques)" of a study that has them: the techniques
    and Q are the study's, and their missing archives are counted as not archived."""
    from pipeline.report.sources import StudyData

    data = StudyData("dep", None)  # nothing archived yet
    de = D.energies(data, 2, ["general", "matching", "no_irs", "low_complexity"], [10.0])
    text = "\n".join(D.section(de, [], Path(".")))
    assert "the study has no" not in text and "not computed" not in text
    assert "2 deployments (0 with an archived case)" in text
    assert (
        "holds in 0 of 0 deployments (-); 2 not judged (0 with a case that did not "
        "converge, 2 with a case not archived)" in text
    )


def test_the_layouts_table_gives_each_deployments_positions(tmp_path, fake_solver):
    """``open_study(...).layouts``: one row per UE and IRS of each deployment, read from the
    archives, equal to the drawn layouts (so the deployment statistics can be redone in a
    notebook); ``export`` writes it beside the other tables."""
    import tomllib

    from pipeline.api import open_study
    from pipeline.study.deployments import scenarios

    doc = _doc()
    path = tmp_path / "dep.toml"
    lines = ['kind = "deployments"', f"techniques = {doc['techniques']!r}".replace("'", '"')]
    lines += ["[sweep]", "Q_mbit = [5, 20]", "[deployments]"]
    for k, v in doc["deployments"].items():
        lines.append(f"{k} = {v!r}".replace("'", '"'))
    path.write_text("\n".join(lines) + "\n")
    assert tomllib.loads(path.read_text())["deployments"]["count"] == 3
    study = load_study(str(path))
    fake_solver(_stage_for(study))
    out = tmp_path / "out"
    S.run_study(study, out, rerun="off")
    s = open_study(str(path), out=out)
    lay = s.layouts
    assert sorted(lay.deployment.unique()) == [0, 1, 2]
    assert set(lay.columns) >= {"deployment", "node", "k", "x_m", "y_m", "height_m", "cases"}
    for i, sc in enumerate(scenarios(study)):
        ue = lay[(lay.deployment == i) & (lay.node == "UE")].sort_values("k")
        irs = lay[(lay.deployment == i) & (lay.node == "IRS")].sort_values("k")
        assert ue[["x_m", "y_m"]].to_numpy().tolist() == [list(p) for p in sc.q_U]
        assert irs[["x_m", "y_m"]].to_numpy().tolist() == [list(p) for p in sc.q_I]
        assert (irs.height_m == sc.H_I).all() and (ue.height_m == sc.H_U).all()
        assert (ue.cases == 8).all()  # 4 techniques x 2 Q on each deployment
    written = s.export()
    assert (out / "dep" / "export" / "layouts.csv") in written
