"""Outcomes say what happened: one vocabulary (pipeline.study.outcomes) from the archived Result to
run.json, the progress line, list, the exit code and the live view.

The real-solver cases use the reduced reference scenario (2 UEs, 2 IRSs, 40 m x 40 m), where
a solve takes well under a second: Q = 1e9 Mbit makes Clarabel stop at the first subproblem
(InsufficientProgress on the machines we measured), max_iterations = 1 stops the SCA at its
iteration limit.
"""

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np

from pipeline.report.listing import list_studies
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study, fake_stage
from pipeline.store import archive as A
from pipeline.study import cases as C
from pipeline.study import outcomes as O
from pipeline.study.assemble import study_from_dict
from pipeline.study.stage import Result

REFERENCE = Path(__file__).parent / "reference" / "study.toml"


def _small(technique="general", Q=2.0, name="small", **solver):
    """A one-case study on the reference scenario (real solver, sub-second)."""
    ref = tomllib.loads(REFERENCE.read_text(encoding="utf-8"))
    return study_from_dict(
        {
            "techniques": [technique],
            "sweep": {"Q_mbit": [Q]},
            "scenario": ref["scenario"],
            "solver": dict(ref["solver"], **solver),
        },
        name,
        f"{name}.toml",
    )


def _log(out, name="small"):
    return json.loads((out / name / "run.json").read_text(encoding="utf-8"))


# --------------------------------------------------------------------------- vocabulary


def test_judge_tells_the_ways_out_of_the_sca_loop_apart():
    ok = {"data_mbit": -1e-6, "V_max_m": -0.3}
    v = O.judge(True, True, "Solved", 5, ok)
    assert (v.outcome, v.ok, v.detail()) == ("converged", True, "converged at iteration 5")
    # iteration limit: the last subproblem was Solved, the loop ran out
    v = O.judge(True, False, "Solved", 8, ok)
    assert v.outcome == "not_converged" and not v.ok
    assert v.detail() == "not converged: iteration limit reached at iteration 8"
    # Clarabel stopped: its status is kept, with the iterate the result is
    v = O.judge(True, False, "InsufficientProgress", 0, ok)
    assert v.outcome == "solver_stopped"
    assert v.detail() == "solver stopped (InsufficientProgress) at iteration 0"
    v = O.judge(True, False, "Solved but not verified (data_mbit=0.2)", 3, ok)
    assert v.outcome == "solver_stopped" and "not verified" in v.detail()
    # Algorithm 2 (closed form) is converged when feasible
    assert O.judge(True, True, "closed_form", 0, ok).detail() == "converged (closed form)"
    # the "converged" discretization: refined and settled, or stopped by the N limit
    v = O.judge(True, True, "Solved", 40, ok, discretization_converged=True, N=1107, refinements=3)
    assert v.ok and v.detail() == "converged at iteration 40 after 3 refinements (N = 1107)"
    v = O.judge(True, True, "Solved", 90, ok, discretization_converged=False, N=2492, refinements=5)
    assert v.outcome == "not_discretization_converged" and not v.ok and v.level == "WARN"
    assert v.detail().startswith(
        "not discretization-converged: the N limit solver.N_max stopped the refinement at N = 2492"
    )
    # an infeasible result stays infeasible whatever its discretization
    assert (
        O.judge(
            False, True, "Solved", 9, {"data_mbit": 0.5}, discretization_converged=False
        ).outcome
        == "infeasible"
    )
    assert [O.TEXT[o] for o in O.OUTCOMES] == [
        "converged",
        "not discretization-converged",
        "not converged",
        "solver stopped",
        "infeasible",
        "failed",
    ]


def test_infeasible_wins_and_names_the_constraint_and_amount():
    res = {"start_m": -1e-6, "data_mbit": 3.25, "tdma_s": 0.004, "V_max_m": -0.5}
    for converged, status in (
        (True, "Solved"),
        (False, "Solved"),
        (False, "NumericalError"),
        (True, "closed_form"),
    ):
        v = O.judge(False, converged, status, 4, res)
        assert v.outcome == "infeasible" and not v.ok
        assert v.violations == {"data_mbit": 3.25, "tdma_s": 0.004}
    d = O.judge(False, False, "InsufficientProgress", 0, res).detail()
    assert d.startswith(
        "infeasible: data delivered >= Q_k (data_mbit) missed by 3.25 Mbit; "
        "TDMA sum_k tau_nk <= T_n (tdma_s) missed by 0.004 s"
    )
    assert d.endswith("; solver stopped (InsufficientProgress) at iteration 0")
    nan = O.judge(False, True, "Solved", 1, {"data_mbit": float("nan")})
    assert nan.violations.keys() == {"data_mbit"} and "not evaluable" in nan.detail()
    assert O.failure("ZeroDivisionError: x").detail() == "failed: ZeroDivisionError: x"


def test_iterate_and_result_log_levels():
    for s in ("Solved", "AlmostSolved", "initial", "closed_form"):
        assert O.iterate_level(s) == "INFO", s
    for s in ("InsufficientProgress", "MaxIterations", "NumericalError", "optimal"):
        assert O.iterate_level(s) == "WARN", s
    assert [
        O.judge(True, True, "Solved", 3).level,
        O.judge(True, False, "Solved", 3).level,
        O.judge(True, False, "NumericalError", 3).level,
        O.judge(False, True, "Solved", 3, {"data_mbit": 1.0}).level,
    ] == ["INFO", "WARN", "ERROR", "ERROR"]


# ------------------------------------------------------------------ real solver, runner


def test_solver_stop_at_iteration_0_is_reported_and_fails_the_run(tmp_path, capsys):
    """Q = 1e9 Mbit: the first subproblem ends InsufficientProgress; the result is the
    (feasible) initial point, which used to be reported "ok" with exit 0."""
    st = _small(Q=1e9)
    assert S.run_study(st, tmp_path, rerun="off") == 1
    (case,) = _log(tmp_path)["cases"]
    # Clarabel's exact word for giving up (InsufficientProgress here) may differ on another
    # CPU (NumericalError was seen on a similar input): any status it does not call solved
    status = case["solver_status"]
    assert status not in O.SOLVED_STATUSES + O.NO_SOLVER_STATUSES
    assert (case["outcome"], case["obtained"], case["iterations"]) == (
        "solver_stopped",
        "computed",
        0,
    )
    assert case["message"] == f"solver stopped ({status}) at iteration 0"
    assert _log(tmp_path)["outcomes"]["solver_stopped"] == 1
    assert not _log(tmp_path)["all_converged"]
    cap = capsys.readouterr()
    assert f"solver stopped ({status}) at iteration 0 [computed]" in cap.out
    assert "SOLVER_STOPPED general Q=1e+09" in cap.err
    # the archived result is what the outcome rests on: feasible, not converged
    _meta, res = A.read_verified(Path(case["archive"]))
    assert res.feasible and not res.converged and res.status == status
    # reused from the cache, it is still not converged: exit 1 again
    assert S.run_study(st, tmp_path, rerun="off") == 1
    (case,) = _log(tmp_path)["cases"]
    assert (case["outcome"], case["obtained"]) == ("solver_stopped", "archived")


def test_iteration_limit_bounds_each_sca_run_of_a_case(tmp_path):
    """max_iterations bounds the coarse phase (solvers/coarse.py) and the run at N apart:
    one coarse solve, the resampled point, one solve at N: iteration 3, not converged."""
    st = _small(Q=2.0, max_iterations=1)
    assert S.run_study(st, tmp_path, rerun="off") == 1
    (case,) = _log(tmp_path)["cases"]
    assert (case["outcome"], case["iterations"]) == ("not_converged", 3)
    (path,) = (tmp_path / "small").glob("general_Q2_*.mcap")
    its = A.read_archive(path).iterates
    assert list(its["solver_status"]) == ["initial", "Solved", "resampled", "Solved"]
    assert list(its["coarsening"]) == [1, 4, 1, 1]


def test_iteration_limit_is_not_converged_and_fails_the_run(tmp_path, capsys, monkeypatch):
    st = _small(Q=2.0, max_iterations=1, coarse_to_fine=1)  # plain: one SCA run at N
    assert S.run_study(st, tmp_path, rerun="off") == 1
    (case,) = _log(tmp_path)["cases"]
    assert (case["outcome"], case["solver_status"], case["iterations"]) == (
        "not_converged",
        "Solved",
        1,
    )
    assert case["message"] == "not converged: iteration limit reached at iteration 1"
    # list counts the outcomes of the archived cases
    import pipeline.study.load as C

    studies = tmp_path / "studies"
    studies.mkdir()
    monkeypatch.setattr(C, "STUDIES_DIR", studies)
    capsys.readouterr()
    assert list_studies(tmp_path) == 0
    row = [l for l in capsys.readouterr().out.splitlines() if l.startswith("small")]
    assert row and "1 not converged" in row[0]


def test_infeasible_result_names_the_constraint_in_run_json(tmp_path, fake_solver):
    def short_of_data(*a, **k):
        for r in fake_stage(*a, **k):
            if isinstance(r, Result):
                r = dataclasses.replace(
                    r, feasible=False, residuals=dict(r.residuals, data_mbit=3.2)
                )
            yield r

    fake_solver(short_of_data)
    assert S.run_study(demo_study(("general",), (3.0,)), tmp_path, rerun="off") == 1
    (case,) = json.loads((tmp_path / "demo" / "run.json").read_text())["cases"]
    assert case["outcome"] == "infeasible" and case["violations"] == {"data_mbit": 3.2}
    assert "data delivered >= Q_k (data_mbit) missed by 3.2 Mbit" in case["message"]


# ----------------------------------------------------------------------------- live view


def _levels(rrd: Path) -> list[tuple[str, str]]:
    """(level, text) of every solver/status TextLog in a recording."""
    from rerun.chunk import RrdReader

    got = []
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.entity_path != "/solver/status":
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        text = next(n for n in names if n.endswith("TextLog:text"))
        level = next(n for n in names if n.endswith("TextLog:level"))
        for t, lv in zip(rb.column(text).to_pylist(), rb.column(level).to_pylist(), strict=True):
            got.append((_flat(lv), _flat(t)))
    return got


def _flat(x):
    while isinstance(x, list):
        x = x[0]
    return x


def test_live_view_logs_solved_iterates_as_info(tmp_path):
    """A real small case: Clarabel's Solved is INFO (it was WARN: the check expected cvxpy's
    'optimal'); a solver stop is an ERROR result."""
    assert S.run_study(_small(Q=2.0), tmp_path, rerun="save") == 0
    logs = _levels(next((tmp_path / "small").glob("*.rrd")))
    iterates = [l for l in logs if l[1].startswith("iteration ")]
    assert len(iterates) >= 3 and any(": Solved," in t for _l, t in iterates)
    assert {lv for lv, _t in logs} == {"INFO"}
    assert [t for _l, t in logs if t.startswith("result: converged at iteration")]
    out = tmp_path / "stopped"
    assert S.run_study(_small(Q=1e9), out, rerun="save") == 1
    logs = _levels(next((out / "small").glob("*.rrd")))
    assert logs[-1][0] == "ERROR"
    # the recovery of pipeline.solvers.problems.ConicSolver was tried and is named, and so
    # is the coarse phase (solvers/coarse.py) that stopped before the run at N
    assert logs[-1][1].startswith(
        "result: solver stopped (InsufficientProgress; recovery "
        "tried: rescaled objective, max_iter 400; before it, the "
        "coarse phase stopped at once (InsufficientProgress; "
    )
    assert ") at iteration 0; status InsufficientProgress; recovery tried" in logs[-1][1]


def test_fake_stage_emits_the_real_statuses():
    recs = list(fake_stage("general", demo_study().scenario, np.full(3, 1.0), None))
    assert [r.solver_status for r in recs[:-1]] == ["initial"] + ["Solved"] * (len(recs) - 2)
    assert O.judge_result(recs[-1]).outcome == "converged"
    assert set(recs[-1].residuals) <= set(O.CONSTRAINTS)


def test_a_case_whose_archive_cannot_be_written_fails_alone(tmp_path, fake_solver, capsys):
    """A directory where a case's .partial must go: that case fails (one line naming it), the
    sweep goes on with the next case, run.json is complete and does not claim all converged,
    and the exit code is 1; the same with --jobs 1 as with worker processes."""
    study = demo_study()
    cases = C.expand_study(study)
    blocked = A.partial_path(cases[1].path(tmp_path))
    blocked.mkdir(parents=True)
    assert S.run_study(study, tmp_path, rerun="off") == 1
    log = _log(tmp_path, "demo")
    assert log["complete"] and not log["all_converged"] and len(log["cases"]) == len(cases)
    by_id = {c["case_id"]: c for c in log["cases"]}
    assert by_id[cases[1].case_id]["outcome"] == "failed"
    assert all(by_id[c.case_id]["outcome"] == "converged" for c in cases if c is not cases[1])
    assert "FAILED" in capsys.readouterr().err
