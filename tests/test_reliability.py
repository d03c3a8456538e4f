"""Per-UE margins chi_k and the target-reliability search of ``[reliability]``
(pipeline/study/reliability.py, pipeline/run/reliability.py, pipeline/report/reliability.py):
the margins are checked like every key and met per UE by the planners; the search's update
and stopping rule on synthetic verifications; the final check on fresh flights; and a real
search run end to end, one after another and on Dask, followed again by the report."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.study import outcomes
from pipeline.study.assemble import study_from_dict
from pipeline.study.cases import expand_study, sca_case
from pipeline.study.reliability import (
    Plan,
    Planned,
    Step,
    Verify,
    next_chi,
    search,
    stop_level,
)
from pipeline.study.schema import ConfigError, Reliability, Scenario, SolverOptions

ROOT = Path(__file__).resolve().parent.parent


def _study(extra: dict | None = None, **top):
    doc = {"techniques": ["general"], "sweep": {"Q_mbit": [100]}}
    doc.update(top)
    for k, v in (extra or {}).items():
        doc.setdefault(k, {}).update(v)
    return study_from_dict(doc, "rel", "rel.toml")


def _cli(*args):
    env = dict(os.environ, PYTHONWARNINGS="default")
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=600,
    )


# ----------------------------------------------------------------- per-UE margins


@pytest.mark.parametrize(
    "chi, needle",
    [
        ([1.0, 2.0], "one margin [Mbit] per UE: 3 value(s)"),
        ([1.0, -2.0, 0.0], "solver.chi_mbit[1] = -2.0 is not allowed; expected a value >= 0"),
        ([], "a margin >= 0 [Mbit], or a list of one per UE"),
        ([1.0, "a", 0.0], "solver.chi_mbit[1] = 'a' is not allowed; expected a number"),
        (True, "solver.chi_mbit = True is not allowed; expected a number"),
        ([0.0, float("inf"), 0.0], "expected a finite number"),
    ],
)
def test_a_bad_per_ue_margin_names_the_key_and_what_is_allowed(chi, needle):
    with pytest.raises(ConfigError) as e:
        _study({"solver": {"chi_mbit": chi}})
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_the_margin_count_follows_the_deployments_k():
    doc = {
        "kind": "deployments",
        "techniques": ["general"],
        "sweep": {"Q_mbit": [50]},
        "deployments": {"count": 1, "K": 2},
        "solver": {"chi_mbit": [1.0, 2.0, 3.0]},
    }
    with pytest.raises(ConfigError, match=r"2 value\(s\) \(deployments.K\)"):
        study_from_dict(doc, "d", "d.toml")


def test_a_scalar_margin_keeps_its_case_id_and_a_list_is_part_of_the_id():
    sc = Scenario()
    plain = sca_case("s", "general", 100.0, sc, SolverOptions())
    zero = sca_case("s", "general", 100.0, sc, SolverOptions(chi_mbit=0.0))
    a = sca_case("s", "general", 100.0, sc, SolverOptions(chi_mbit=(1.0, 2.0, 3.0)))
    b = sca_case("s", "general", 100.0, sc, SolverOptions(chi_mbit=(3.0, 2.0, 1.0)))
    assert plain.case_id == zero.case_id  # every archive made before keeps its id
    assert len({plain.case_id, a.case_id, b.case_id}) == 3
    assert _study({"solver": {"chi_mbit": [1, 2, 3]}}).solver.chi_mbit == (1.0, 2.0, 3.0)
    assert SolverOptions(chi_mbit=4.0).chi_per_ue(3) == (4.0, 4.0, 4.0)


@pytest.mark.parametrize("technique", ["general", "low_complexity"])
def test_each_ue_gets_its_own_margin_from_the_planner(technique):
    """The plan delivers Q + chi_k to UE k in closed form (the constraint it was planned
    for), and is judged feasible against Q."""
    from pipeline.solvers import stage
    from pipeline.study.stage import Result

    chi = (12.0, 0.0, 30.0)
    Q = 100.0
    res = [
        r
        for r in stage(technique, Scenario(), np.full(3, Q), SolverOptions(chi_mbit=chi))
        if isinstance(r, Result)
    ][-1]
    assert res.feasible
    want = Q + np.asarray(chi)
    # the planners meet their constraints to within their tolerances (Clarabel's 1e-8
    # relative feasibility, scaled by the SCA's data rows; Algorithm 2 in closed form)
    assert np.all(res.data_mbit >= want * (1 - 1e-6)), (res.data_mbit, want)
    # and the margins are per UE: UE 3's data is not UE 2's plus 30 Mbit for nothing
    assert res.data_mbit[2] > res.data_mbit[1] + 20.0


# ----------------------------------------------------------------- the search's rule


def _step(i, chi, p, tail, planned, energy=1000.0):
    return Step(
        i,
        None,
        tuple(chi),
        outcomes.CONVERGED,
        "",
        energy,
        np.asarray(p, float),
        np.asarray(tail, float),
        np.asarray(planned, float),
    )


def test_next_chi_moves_only_the_ues_that_need_it():
    stop, over = 0.96, 0.975
    # UE 1 below the stopping level: scaled by Q / x from its planned data; UE 2 in the
    # band: kept; UE 3 loose with a margin: lowered (the margins cost energy) ...
    s = _step(0, (0.0, 5.0, 10.0), (0.5, 0.965, 0.999), (90.0, 100.0, 120.0), (100, 105, 110))
    new = next_chi([s], 100.0, stop, over, lower=True)
    assert new[0] == pytest.approx(100.0 * 100.0 / 90.0 - 100.0, abs=0.5e-4)  # rounded
    assert new[1] == 5.0
    assert new[2] == 0.0  # 110 * 100 / 120 - 100 < 0: a margin is never negative
    # ... but kept where they cost nothing
    assert next_chi([s], 100.0, stop, over, lower=False)[2] == 10.0
    # a quantile at or below zero grows the planned data by GROWTH_MAX at most
    z = _step(0, (0.0,), (0.0,), (0.0,), (100.0,))
    assert next_chi([z], 100.0, stop, over, lower=True) == (300.0,)


def test_next_chi_takes_the_secant_between_a_bracket():
    stop, over = 0.96, 0.975
    a = _step(0, (0.0,), (0.5,), (90.0,), (100.0,))
    b = _step(1, (20.0,), (0.99,), (110.0,), (120.0,))
    c = _step(2, (8.0,), (0.9,), (98.0,), (108.0,))
    # between (8, 98) and (20, 110): x = Q at chi = 8 + 2 * 12 / 12 = 10
    assert next_chi([a, b, c], 100.0, stop, over, lower=True) == pytest.approx((10.0,))


def _drive(rel, deliver, plans_fail=(), check_p=None, missing=()):
    """Run the search of one case on synthetic answers: ``deliver(chi) -> [F x K]`` data
    delivered per flight, the same flights at every step (its search flights); the fresh
    flights are ``deliver`` of another sample unless ``check_p`` fixes P(Q met) there.
    Returns (the Search, the requests in order)."""
    base = sca_case("rel", "general", 100.0, Scenario(), SolverOptions())
    gen = search(base, rel)
    reqs, answer = [], None
    req = next(gen)
    while True:
        reqs.append(req)
        if isinstance(req, Plan):
            step = len([r for r in reqs if isinstance(r, Plan)]) - 1
            chi = np.asarray(req.case.solver.chi_per_ue(3))
            if step in plans_fail:
                answer = Planned(outcomes.SOLVER_STOPPED, "solver stopped (test)")
            elif ("plan", step) in missing:
                answer = None
            else:
                energy = 1000.0 + 10.0 * chi.sum()  # margins cost energy
                res = SimpleNamespace(
                    energy_j=energy,
                    q_m=np.zeros((2, 2)),
                    T_s=np.ones(1),
                    tau_s=np.ones((1, 3)),
                    eta_s=None,
                )
                answer = Planned(outcomes.CONVERGED, "converged", res)
        else:
            chi = np.asarray(req.case.solver.chi_per_ue(3))
            D = deliver(chi, req.settings["seed"])
            p = (D >= 100.0).mean(axis=0)
            if req.role == "check" and check_p is not None:
                p = np.asarray(check_p, float)
            answer = {
                "p_met": p,
                "delivered_mbit": D,
                "planned_mbit": 100.0 + chi,
                "mean_mbit": D.mean(axis=0),
            }
            if ("verify", req.role) in missing:
                answer = None
        try:
            req = gen.send(answer)
        except StopIteration as stop:
            return stop.value, reqs


def _gaussian(sd=0.04):
    """Delivered data = planned (Q + chi_k) times a lognormal-ish factor per flight, drawn
    once per seed (common random numbers across steps)."""
    cache = {}

    def deliver(chi, seed):
        if seed not in cache:
            cache[seed] = np.random.default_rng(seed).normal(1.0, sd, size=(2000, 3))
        return (100.0 + chi) * cache[seed]

    return deliver


def test_the_search_meets_the_target_and_checks_on_fresh_flights():
    rel = Reliability()
    s, reqs = _drive(rel, _gaussian())
    assert s.outcome == outcomes.RELIABLE, s.detail
    assert len(s.steps) <= 3
    stop = stop_level(rel.target, rel.flights)
    assert np.all(s.final.p_met >= stop)
    assert np.all(s.steps[0].p_met < rel.target)  # chi = 0 meets Q in about half the flights
    # the margins are what a 4 % spread needs at the aimed quantile, about 1.8 sd
    z = 1.8 * 0.04 * 100
    assert np.all(np.abs(np.asarray(s.final.chi_mbit) - z) < 2.5), s.final.chi_mbit
    # the last request is the check, on the chosen plan, with the check's own seed
    checks = [r for r in reqs if isinstance(r, Verify) and r.role == "check"]
    searches = [r for r in reqs if isinstance(r, Verify) and r.role == "search"]
    assert len(checks) == 1 and reqs[-1] is checks[0]
    assert checks[0].settings["seed"] == rel.check_seed != rel.seed
    assert {r.settings["seed"] for r in searches} == {rel.seed}
    assert checks[0].case.case_id == s.final.case.case_id
    assert np.all(s.check.p_met >= rel.target)
    assert np.all(s.check.lower <= s.check.p_met) and np.all(s.check.p_met <= s.check.upper)


def test_a_fresh_check_below_the_target_is_unconfirmed():
    s, _ = _drive(Reliability(), _gaussian(), check_p=[0.97, 0.949, 0.99])
    assert s.outcome == outcomes.UNCONFIRMED
    assert "below 0.95 for UE 2" in s.detail


def test_the_step_bound_ends_a_search_that_has_not_met_the_target():
    rel = dataclasses.replace(Reliability(), max_steps=1)
    s, reqs = _drive(rel, _gaussian())
    assert s.outcome == outcomes.NOT_REACHED
    assert len(s.steps) == 1 and "reliability.max_steps" in s.detail
    assert s.check is not None  # the last plan is still flown on fresh flights


def test_a_failed_plan_or_a_missing_archive_ends_the_search_saying_so():
    s, _ = _drive(Reliability(), _gaussian(), plans_fail=(1,))
    assert s.outcome == outcomes.PLAN_FAILED and "step 1" in s.detail and s.check is None
    s, _ = _drive(Reliability(), _gaussian(), missing=(("plan", 1),))
    assert s.outcome == outcomes.INCOMPLETE and "step 1 has no archive" in s.detail
    s, _ = _drive(Reliability(), _gaussian(), missing=(("verify", "check"),))
    assert s.outcome == outcomes.INCOMPLETE and "final check" in s.detail


def test_the_cheapest_plan_that_met_the_target_is_the_searchs():
    """A first raise that overshoots (a loose, costly margin) is refined down, the refined
    step misses the target, and the step bound ends the search: its plan is the cheapest
    step that met the stopping level (step 1), not the last (step 2)."""
    rel = dataclasses.replace(Reliability(), max_steps=3)
    noise = _gaussian(sd=0.1)

    def deliver(chi, seed):  # more margin than 18 Mbit serves better, 10-18 worse
        factor = np.where(chi > 18, 1.05, np.where(chi > 10, 0.9, 1.0))
        return noise(chi, seed) * factor

    s, reqs = _drive(rel, deliver)
    stop = stop_level(rel.target, rel.flights)
    assert [bool(np.all(x.p_met >= stop)) for x in s.steps] == [False, True, False]
    assert s.chosen == 1 and s.final is s.steps[1] and s.ended_by == "max_steps"
    assert s.outcome == outcomes.RELIABLE and "while a margin was loose" in s.detail
    check = [r for r in reqs if isinstance(r, Verify) and r.role == "check"][0]
    assert check.case.case_id == s.steps[1].case.case_id


def test_margins_that_would_repeat_stall_the_search():
    """UE 1 gets a tenth of Q whatever its margin: its margin grows (4x per step at most,
    9 Q at most), then the next margins are the last again: stalled, not a loop."""
    rel = dataclasses.replace(Reliability(), max_steps=20)
    noise = _gaussian()

    def deliver(chi, seed):
        D = noise(chi, seed)
        D[:, 0] = 10.0
        return D

    s, _ = _drive(rel, deliver)
    assert s.outcome == outcomes.STALLED and s.ended_by == "stalled", s.detail
    assert s.steps[-1].chi_mbit[0] == 900.0  # CHI_MAX_FACTOR * Q
    assert len(s.steps) < 20 and "below 0.9597 for UE 1" in s.detail


# ----------------------------------------------------------------- [reliability] checks


@pytest.mark.parametrize(
    "table, top, needle",
    [
        ({"target": 1.0}, {}, "reliability.target = 1.0 is not allowed; expected a probability"),
        ({"target": 0.95, "check_seed": 7, "seed": 7}, {}, "reliability.check_seed = 7"),
        ({"los": ["fixed", "geometric"]}, {}, "one of fixed, geometric (one model)"),
        ({"max_steps": 0}, {}, "reliability.max_steps = 0 is not allowed; expected a value > 0"),
        ({"max_steps": 21}, {}, "an integer from 1 to 20"),
        (
            {"flights": 50},
            {},
            "fewer than 5 flights below the quantile the search aims at; "
            "reliability.flights must be at least 342",
        ),
        ({"taget": 0.9}, {}, "did you mean reliability.target?"),
        ({}, {"kind": "rate"}, "kind = 'sca' study"),
    ],
)
def test_a_bad_reliability_table_names_the_key(table, top, needle):
    with pytest.raises(ConfigError) as e:
        _study({"reliability": table}, **top)
    assert needle in str(e.value), str(e.value)


def test_a_swept_margin_is_refused_with_a_search():
    doc = {
        "techniques": ["general"],
        "sweep": {"Q_mbit": [100], "solver.chi_mbit": [0.0, 5.0]},
        "reliability": {},
    }
    with pytest.raises(ConfigError, match="finds the margins itself"):
        study_from_dict(doc, "rel", "rel.toml")


# ----------------------------------------------------------------- end to end


SMALL = """
title = "a small reliability search"
techniques = ["general", "low_complexity"]
[sweep]
Q_mbit = [100]
[reliability]
flights = 500
"""


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """The small study run once through the CLI (real SCA solves, one job, .rrd views)."""
    root = tmp_path_factory.mktemp("rel")
    path = root / "small.toml"
    path.write_text(SMALL)
    out = root / "out"
    r = _cli("run", str(path), "--out", str(out), "--jobs", "1", "--rerun", "save")
    return SimpleNamespace(path=path, out=out, run=r)


def test_every_step_is_an_ordinary_archived_case_chained_by_its_start(searched):
    from pipeline.store import archive

    r = searched.run
    assert r.returncode == 0, r.stderr[-3000:]
    assert "searches: 2 reliable" in r.stdout
    doc = json.loads((searched.out / "small" / "run.json").read_text())
    assert doc["all_converged"] is True
    found = {(s["technique"], s["Q_mbit"]): s for s in doc["searches"]}
    g = found[("general", 100.0)]
    assert len(g["steps"]) >= 2  # chi = 0 misses Q in about half the flights at Q = 100
    previous = None
    for st in g["steps"]:
        meta, res = archive.read_verified(searched.out / "small" / st["archive"])
        case = meta["case"]
        assert case.get("start_case_id") == previous  # step 0 starts as the study says
        assert list(res.Q_mbit) == [100.0] * 3
        assert np.all(res.data_mbit >= 100.0 + np.asarray(st["chi_mbit"]) - 1e-6)
        previous = st["case_id"]
    # the warm start: step 1 starts from step 0's plan (scaled up to its margins), not from
    # the paper's hover-and-transmit start, so its iteration 0 is within a few % of step 0
    a0 = archive.read_archive(searched.out / "small" / g["steps"][0]["archive"])
    a1 = archive.read_archive(searched.out / "small" / g["steps"][1]["archive"])
    e0_final, e1_start = a0.result.energy_j, a1.iterates["energy_j"].iloc[0]
    e0_start = a0.iterates["energy_j"].iloc[0]
    assert abs(e1_start / e0_final - 1) < 0.05 < abs(e0_start / e0_final - 1)
    # Algorithm 2 has no SCA to start: its steps re-plan from scratch
    lc = found[("low_complexity", 100.0)]
    for st in lc["steps"]:
        meta, _ = archive.read_verified(searched.out / "small" / st["archive"])
        assert "start_case_id" not in meta["case"]


def test_the_fresh_check_is_another_verification_of_the_chosen_plan(searched):
    from pipeline.store import archive

    doc = json.loads((searched.out / "small" / "run.json").read_text())
    rel = Reliability(flights=500)
    for s in doc["searches"]:
        check_id = s["check"]["case_id"]
        ver = [
            archive.read_archive(p)
            for p in sorted((searched.out / "small" / "verify").glob("*.mcap"))
        ]
        mine = [v for v in ver if v.case["source_case_id"] == check_id]
        roles = {v.case["reliability"]: v for v in mine}
        assert set(roles) == {"search", "check"}
        assert roles["check"].verification["settings"]["seed"] == rel.check_seed
        assert roles["search"].verification["settings"]["seed"] == rel.seed
        # other flights: the delivered data differ, and the check's P is the one recorded
        a = roles["check"].verification["delivered_mbit"]
        b = roles["search"].verification["delivered_mbit"]
        assert a.shape == b.shape and not np.allclose(a, b)
        assert np.allclose(roles["check"].verification["p_met"], s["check"]["p_met"])
        assert min(s["check"]["p_met"]) >= 0.95


def test_the_report_follows_the_same_searches_and_a_rerun_computes_nothing(searched):
    from pipeline.report import reliability as R
    from pipeline.study.load import load_study

    study = load_study(str(searched.path))
    d = R.load(study, searched.out)
    doc = json.loads((searched.out / "small" / "run.json").read_text())
    assert not d.problems
    for s in doc["searches"]:
        got = d.at(s["technique"], s["Q_mbit"])
        assert [x.case.case_id for x in got.steps] == [x["case_id"] for x in s["steps"]]
        assert got.outcome == s["outcome"]
    summary = (searched.out / "small" / "summary.md").read_text()
    assert "Meeting Q with probability 0.95" in summary
    assert (searched.out / "figures" / "small.png").is_file()
    from pipeline.run.live import search_rrd_name

    rrds = [searched.out / "small" / search_rrd_name(c) for c in expand_study(study)]
    before = [p.stat().st_mtime_ns for p in rrds]
    again = _cli("run", str(searched.path), "--out", str(searched.out), "--jobs", "1")
    assert again.returncode == 0, again.stderr[-2000:]
    assert "[computed]" not in again.stdout and "verified on the" in again.stdout
    assert "[computed]" not in again.stdout.replace("[cached]", "")
    assert "searches: 2 reliable" in again.stdout
    # a rerun that made nothing keeps the recordings as they were (and leaves no .partial)
    assert [p.stat().st_mtime_ns for p in rrds] == before
    assert not list((searched.out / "small").glob("*.partial"))


def test_the_search_view_records_margins_and_p_per_step(searched):
    from pipeline.run.live import SEARCH_TIMELINE, rrd_summary, search_rrd_name

    study_cases = expand_study(study_from_dict_small(searched.path))
    g = next(c for c in study_cases if c.technique == "general")
    rrd = searched.out / "small" / search_rrd_name(g)
    assert rrd.is_file()
    entities = rrd_summary(rrd, SEARCH_TIMELINE)
    doc = json.loads((searched.out / "small" / "run.json").read_text())
    n = len(next(s for s in doc["searches"] if s["technique"] == "general")["steps"])
    for k in (1, 2, 3):
        assert entities[f"/reliability/chi/ue{k}"] == list(range(n))
        assert entities[f"/reliability/p_met/ue{k}"] == list(range(n))
    assert "/reliability/log" in entities


def study_from_dict_small(path):
    from pipeline.study.load import load_study

    return load_study(str(path))


def test_a_missing_step_makes_the_report_say_incomplete(searched, tmp_path):
    import shutil

    from pipeline.report import reliability as R

    out = tmp_path / "out"
    shutil.copytree(searched.out, out)
    doc = json.loads((out / "small" / "run.json").read_text())
    g = next(s for s in doc["searches"] if s["technique"] == "general")
    (out / "small" / g["steps"][1]["archive"]).unlink()
    d = R.load(study_from_dict_small(searched.path), out)
    s = d.at("general", 100.0)
    assert s.outcome == outcomes.INCOMPLETE and "step 1 has no archive" in s.detail
    assert any("step 1" in p for p in d.problems)
    assert d.at("low_complexity", 100.0).outcome == outcomes.RELIABLE


def test_on_dask_the_steps_are_queued_and_reach_the_same_searches(searched, tmp_path):
    """Two local workers: each search's next step is submitted when its case is done; the
    steps are the same cases (ids) as one job's, to the SCA's tolerance in energy."""
    from pipeline.run.sweep import run_study
    from pipeline.study.load import load_study

    out = tmp_path / "out"
    rc = run_study(load_study(str(searched.path)), out, jobs=2, rerun="off")
    assert rc == 0
    one = json.loads((searched.out / "small" / "run.json").read_text())["searches"]
    two = json.loads((out / "small" / "run.json").read_text())["searches"]
    key = {(s["technique"], s["Q_mbit"]): s for s in one}
    for s in two:
        o = key[(s["technique"], s["Q_mbit"])]
        assert s["outcome"] == o["outcome"] == outcomes.RELIABLE
        assert len(s["steps"]) == len(o["steps"])
        for a, b in zip(s["steps"], o["steps"], strict=True):
            # the margins are rounded (1e-4 Mbit), so the steps are the same cases
            assert a["case_id"] == b["case_id"] and a["chi_mbit"] == b["chi_mbit"]
            assert a["energy_j"] == pytest.approx(b["energy_j"], rel=1e-6)


def test_a_busy_or_unreadable_step_leaves_the_search_unfinished_not_failed(
    searched, tmp_path, monkeypatch
):
    """The run's view agrees with the report's: a step another run holds (busy), a plan
    that cannot be read, or a verification that cannot be made end the search
    ``incomplete`` with a line on stderr, and never stop the sweep."""
    from pipeline.run.reliability import Searches
    from pipeline.run.runner import Outcome
    from pipeline.study.load import load_study

    study = load_study(str(searched.path))
    lines = []

    def log(text, file=None):
        lines.append(text)

    cases = expand_study(study)
    g = next(c for c in cases if c.technique == "general")
    base = dict(case_id=g.case_id, technique="general", Q_mbit=100.0)

    def outcome_of(**kw):
        return Outcome(**{**base, "archive": str(g.path(searched.out)), "outcome": None, **kw})

    # busy in another run
    s = Searches([study], {study.name: cases}, tmp_path / "o1", False, log=log)
    assert s.on_finished(g, outcome_of(obtained="busy", message="busy: another run")) == []
    assert s.done[(study.name, g.case_id)].outcome == outcomes.INCOMPLETE
    # a converged plan whose archive cannot be read
    s = Searches([study], {study.name: cases}, tmp_path / "o2", False, log=log)
    gone = outcome_of(outcome=outcomes.CONVERGED, archive=str(tmp_path / "gone.mcap"))
    assert s.on_finished(g, gone) == []
    assert s.done[(study.name, g.case_id)].outcome == outcomes.INCOMPLETE
    # a plan that reads, but whose verification fails: the failure is this search's, one line
    import pipeline.run.verify as V

    def broken(*a, **k):
        raise RuntimeError("the simulation failed (test)")

    monkeypatch.setattr(V, "verify_case", broken)
    s = Searches([study], {study.name: cases}, tmp_path / "o3", False, log=log)
    assert s.on_finished(g, outcome_of(outcome=outcomes.CONVERGED)) == []
    done = s.done[(study.name, g.case_id)]
    assert done.outcome == outcomes.INCOMPLETE and "no verification" in done.detail
    assert any("not verified" in x for x in lines) and any("busy" in x for x in lines)


def test_report_names_a_missing_step_and_refuses_a_corrupt_one(searched, tmp_path, capsys):
    """``report`` follows the searches of a study it has a file of: a step archive that is
    not there is missing (exit 2 unless --allow-missing, then listed), one that fails
    verification is an error even with --allow-missing."""
    import shutil

    from pipeline.report.build import build_report

    studies = tmp_path / "studies"
    studies.mkdir()
    shutil.copy(searched.path, studies / "small.toml")
    doc = json.loads((searched.out / "small" / "run.json").read_text())
    g = next(s for s in doc["searches"] if s["technique"] == "general")
    step1 = g["steps"][1]["archive"]

    gone = tmp_path / "gone"
    shutil.copytree(searched.out, gone)
    (gone / "small" / step1).unlink()
    capsys.readouterr()
    assert build_report(gone, allow_missing=False, studies_dir=studies) == 2
    assert step1 in capsys.readouterr().err
    assert build_report(gone, allow_missing=True, studies_dir=studies) == 0
    err = capsys.readouterr().err
    assert "small" in err and step1 in err

    bad = tmp_path / "bad"
    shutil.copytree(searched.out, bad)
    f = bad / "small" / step1
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    assert build_report(bad, allow_missing=True, studies_dir=studies) == 2
    assert "failed verification" in capsys.readouterr().err


def test_two_runs_at_once_share_the_steps_and_their_verifications(searched, tmp_path):
    """Two runs of one study into one --out: each step is computed once (the case claim)
    and each verification once (the other run waits for it and reuses it); both end with
    every search reliable, no traceback."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONWARNINGS="default")
    cmd = [sys.executable, "-m", "pipeline", "run", str(searched.path), "--out", str(out)]
    procs = [
        subprocess.Popen(
            [*cmd, "--jobs", "1", "--rerun", "off"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    got = [p.communicate(timeout=600) for p in procs]
    for p, (so, se) in zip(procs, got, strict=True):
        assert p.returncode == 0, se[-3000:]
        assert "Traceback" not in se and "searches: 2 reliable" in so
    computed = sum(so.count("[computed]") for so, _ in got)
    doc = json.loads((out / "small" / "run.json").read_text())
    n_steps = sum(len(s["steps"]) for s in doc["searches"])
    n_ver = len(list((out / "small" / "verify").glob("*.mcap")))
    # every step's plan once, and every verification once, over both runs
    assert computed <= n_steps + n_ver, (computed, n_steps, n_ver)


def test_lowering_loose_margins_gives_up_when_it_finds_no_cheaper_plan():
    """Margins of 20 Mbit and more serve UE k well, any smaller positive margin badly: the
    first raise is loose and costly, lowering it misses the target, and after
    REFINE_PATIENCE steps without a cheaper plan that meets the stopping level the search
    ends ("refined") with the cheapest one that did."""
    from pipeline.study.reliability import REFINE_PATIENCE

    rel = dataclasses.replace(Reliability(), max_steps=20)
    noise = _gaussian(sd=0.1)

    def deliver(chi, seed):
        return noise(chi, seed) * np.where(chi >= 20, 1.05, np.where(chi > 0, 0.8, 1.0))

    s, _ = _drive(rel, deliver)
    stop = stop_level(rel.target, rel.flights)
    met = [x for x in s.steps if np.all(x.p_met >= stop)]
    assert s.ended_by == "refined" and s.outcome == outcomes.RELIABLE, s.detail
    assert len(s.steps) < rel.max_steps
    assert s.final.energy_j == min(x.energy_j for x in met)
    assert s.steps[-1].index - s.chosen == REFINE_PATIENCE
    assert "found no cheaper plan in 2 steps" in s.detail


def test_run_json_lists_unfinished_searches_like_finished_ones(searched):
    """A search without an end (the run stopped) has every key of a finished one, in the
    study's case order."""
    from pipeline.run.reliability import Searches
    from pipeline.study.load import load_study

    study = load_study(str(searched.path))
    cases = expand_study(study)
    s = Searches([study], {study.name: cases}, searched.out, False, log=lambda *a, **k: None)
    rec = s.record(study.name)  # nothing ran: both searches wait for their step 0
    done = json.loads((searched.out / "small" / "run.json").read_text())["searches"]
    assert [x["case_id"] for x in rec] == [c.case_id for c in cases]
    assert all(set(x) == set(done[0]) for x in rec)
    assert all(x["outcome"] == outcomes.INCOMPLETE and x["steps"] == [] for x in rec)
