"""The two formulations of the SCA subproblems (solver.backend): the hand-assembled standard
form (solvers/problems.py) and the cvxpy atoms (solvers/cvxpy_problems.py) solve the same
problems, so the SCA iterates of the two agree."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import link_gains
from pipeline.solvers import cvxpy_problems, problems, sca
from pipeline.solvers.initial import initial_point
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

TECHS = ("general", "matching", "no_irs")
# The small instance: the default deployment with 10-m segments (N = 45 instead of 328).
SMALL = dataclasses.replace(Scenario(), Delta_max=10.0)
Q_MBIT = 100.0
# Clarabel's default tolerances (1e-8) fix the subproblem's optimal VALUE to ~1e-9, but its
# optimal point only in the directions the objective sees: E_tot at the tightened point
# (sca.tighten) then differs between two formulations by up to ~2e-5 relative (measured on
# this instance).  At 1e-10 for both backends the first three iterates agree to < 7e-7
# (measured), inside the 1e-6.
TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-10}


def run(backend: str, technique: str, **opts):
    records = list(
        sca.solve(
            SMALL, technique, np.full(SMALL.K, Q_MBIT), SolverOptions(backend=backend, **opts)
        )
    )
    its = [r for r in records if isinstance(r, Iterate)]
    (res,) = [r for r in records if isinstance(r, Result)]
    return its, res


@pytest.mark.parametrize("technique", TECHS)
def test_sca_iterates_of_both_backends_agree(technique, monkeypatch):
    """First 3 iterates' E_tot within 1e-6 relative, the final energies within 1e-5, and both
    results verified on the original problem."""
    monkeypatch.setattr(problems, "CLARABEL_SETTINGS", TIGHT)
    its_d, res_d = run("direct", technique)
    its_c, res_c = run("cvxpy", technique)
    E_d = np.array([it.energy_j for it in its_d[:4]])
    E_c = np.array([it.energy_j for it in its_c[:4]])
    assert len(E_d) == len(E_c) == 4
    np.testing.assert_allclose(E_c, E_d, rtol=1e-6, atol=0.0)
    assert res_c.energy_j == pytest.approx(res_d.energy_j, rel=1e-5)
    for res in (res_d, res_c):
        assert res.feasible and res.converged, (res.status, res.residuals)


@pytest.mark.parametrize("technique", TECHS)
def test_direct_assembly_and_cvxpy_have_the_same_optimum(technique):
    """One subproblem (first SCA iteration from the initial point, Delta_max = 25 m, N = 23):
    both solved by Clarabel to its default 1e-8 gap, so 1e-6 relative agreement of the
    optimal values leaves room only for solver noise.  The cvxpy side is the backend itself
    (no loop formulation of its own)."""
    sc = dataclasses.replace(Scenario(), Delta_max=25.0)
    Q = np.full(sc.K, 100.0)
    g = link_gains(sc)
    g = g.without_irs() if technique == "no_irs" else g
    st = sca.tighten(sc, technique, g, initial_point(sc, technique, Q, SolverOptions(), g))
    direct = problems.DirectBackend(sc, technique, Q).step(st.lin)
    cvx = cvxpy_problems.CvxpyBackend(sc, technique, Q).step(st.lin)
    assert direct.status == cvx.status == "Solved"
    assert cvx.objective_j == pytest.approx(direct.objective_j, rel=1e-6)
    assert cvx.values.keys() == direct.values.keys()
    assert cvx.values["tau"].shape == direct.values["tau"].shape
    N = st.lin.q_l.shape[0] - 1
    assert cvx.values["tau"].shape == (N, sc.K)
    if technique == "matching":
        assert cvx.values["eta"].shape == direct.values["eta"].shape == (N, sc.W, sc.K)
        # the same layout: eta[n, w, k] of one backend is eta[n, w, k] of the other
        np.testing.assert_allclose(
            cvx.values["eta"].sum(axis=0), direct.values["eta"].sum(axis=0), rtol=1e-3, atol=1e-6
        )


def test_dpp_and_constants_give_the_same_iterates():
    """The DPP variant (compiled once, parameters refilled) solves the same problems as the
    constants variant: two SCA iterations of no_irs on a coarse instance."""
    sc = dataclasses.replace(Scenario(), Delta_max=25.0)
    Q = np.full(sc.K, 100.0)
    g = link_gains(sc).without_irs()
    st = sca.tighten(sc, "no_irs", g, initial_point(sc, "no_irs", Q, SolverOptions(), g))
    both = [cvxpy_problems.CvxpyBackend(sc, "no_irs", Q, dpp=dpp) for dpp in (False, True)]
    for _ in range(2):
        steps = [b.step(st.lin) for b in both]
        assert steps[1].objective_j == pytest.approx(steps[0].objective_j, rel=1e-6)
        st = sca.tighten(sc, "no_irs", g, sca._point_from(steps[0].values, False, sc))
    assert both[1]._data.params, "the DPP variant must hold parameters"


def test_backend_is_part_of_the_case_identity():
    from pipeline.study.cases import case_id, identity_from_dicts

    ids = {
        b: case_id(
            identity_from_dicts(
                "general", Scenario().to_dict(), [100.0] * 3, SolverOptions(backend=b).to_dict()
            )
        )
        for b in ("direct", "cvxpy")
    }
    assert ids["direct"] != ids["cvxpy"]


@pytest.mark.parametrize("key,other", [("acceleration", "none"), ("coarse_to_fine", 1)])
def test_accelerations_at_their_defaults_keep_the_case_id_of_the_code_before_them(key, other):
    """solver.acceleration = "extrapolation" and solver.coarse_to_fine = 4 (the defaults) are
    left out of the case id, so a case keeps the id an archive written before the keys had
    (diff compares the two code versions case by case); another value is another case; low
    complexity ignores the keys."""
    from pipeline.study.cases import case_id, identity_from_dicts

    sc = Scenario().to_dict()
    before = {
        k: v
        for k, v in SolverOptions().to_dict().items()
        if k not in ("acceleration", "coarse_to_fine")
    }

    def cid(technique, solver):
        return case_id(identity_from_dicts(technique, sc, [100.0] * 3, solver))

    default = SolverOptions().to_dict()
    plain = SolverOptions(**{key: other}).to_dict()
    assert (default["acceleration"], default["coarse_to_fine"]) == ("extrapolation", 4)
    assert cid("matching", default) == cid("matching", before)
    assert cid("matching", plain) != cid("matching", default)
    assert (
        cid("low_complexity", plain)
        == cid("low_complexity", default)
        == cid("low_complexity", before)
    )


@pytest.mark.parametrize("K,W", [(1, 1), (3, 0)])
def test_cvxpy_backend_on_the_special_cases(K, W):
    """SISU (P3) and no IRS at all (W = 0; the main parity test has K = 3, W = 4): the
    cvxpy backend's final energy is the direct one's within 1e-5 (measured: <= 2e-7) for
    every technique that applies."""
    sc = dataclasses.replace(SMALL, q_U=Scenario().q_U[:K], q_I=Scenario().q_I[:W])
    for technique in TECHS if W else ("general", "no_irs"):
        E = []
        for backend in ("direct", "cvxpy"):
            res = list(sca.solve(sc, technique, np.full(K, 150.0), SolverOptions(backend=backend)))[
                -1
            ]
            assert res.feasible and res.converged, (technique, backend, res.status)
            E.append(res.energy_j)
        assert E[1] == pytest.approx(E[0], rel=1e-5), technique


def test_cvxpy_backend_keeps_an_almost_solved_answer_and_retries_a_failure(monkeypatch):
    """An optimal-inaccurate (AlmostSolved) solve is kept as it is (the SCA verifies it); a
    solve that raises is tried once more with twice the iteration limit, and the step says
    so; when that raises too, the step is a SolverError with the recovery named."""
    import cvxpy as cp

    from pipeline.model.channel import link_gains
    from pipeline.solvers import sca
    from pipeline.solvers.cvxpy_problems import CvxpyBackend
    from pipeline.solvers.initial import initial_point
    from pipeline.study.schema import Scenario, SolverOptions

    sc = dataclasses.replace(Scenario(), Delta_max=10.0)
    g = link_gains(sc)
    Q = np.full(sc.K, 100.0)
    st = sca.tighten(sc, "general", g, initial_point(sc, "general", Q, SolverOptions(), g))
    calls = []
    real = cp.Problem.solve

    def flaky(self, *a, **k):
        calls.append(k.get("max_iter"))
        if len(calls) == 1:
            raise cp.SolverError("Solver 'CLARABEL' failed.")
        return real(self, *a, **k)

    monkeypatch.setattr(cp.Problem, "solve", flaky)
    step = CvxpyBackend(sc, "general", Q).step(st.lin)
    assert calls == [None, 400] and step.status == "Solved"
    assert step.recovery == "solved again with max_iter 400" and step.ipm_iterations > 0

    calls.clear()
    monkeypatch.setattr(
        cp.Problem,
        "solve",
        lambda self, *a, **k: (
            calls.append(k.get("max_iter")),
            (_ for _ in ()).throw(cp.SolverError("no")),
        )[1],
    )
    step = CvxpyBackend(sc, "general", Q).step(st.lin)
    assert calls == [None, 400] and step.status.startswith("SolverError")
    assert step.recovery == "solved again with max_iter 400" and not step.values
