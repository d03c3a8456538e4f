"""low_complexity_speed (solvers/lowcomplexity_speed.py) and its fixed-path solve
(solvers/speedprofile.py): the solve against an independent formulation, the compass search,
and the invariants of its plans."""

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.sparse import coo_matrix, vstack

from pipeline.model.channel import link_gains
from pipeline.model.power import (
    flight_power,
    flight_power_slope,
    max_endurance_speed,
    segment_energy,
    trajectory_energy,
)
from pipeline.solvers import lowcomplexity, lowcomplexity_speed
from pipeline.solvers.feasibility import verify
from pipeline.solvers.speedprofile import SpeedModel, solve_fixed_path
from pipeline.study.outcomes import CONVERGED, judge_result
from pipeline.study.schema import Scenario, SolverOptions


def _lp_reference(sc, D, R, Q, rounds=60):
    """The fixed-path problem solved another way: its primal, the envelope h-tilde(T) = T
    P(max(D/T, V_me)) as the maximum of tangent planes in an LP (HiGHS), tangents added at
    each segment's solution (Kelley) until the LP value and the true cost of its point agree
    to 1e-9.  Returns (lower, upper) [J]."""
    N, K = R.shape
    V_me = max_endurance_speed(sc)
    n_var = N + N * K + N
    c = np.concatenate([np.zeros(N), np.full(N * K, sc.P_c), np.ones(N)])
    col = N + np.arange(N)[:, None] * K + np.arange(K)[None, :]
    n = np.arange(N)
    tdma = coo_matrix(
        (
            np.concatenate([np.ones(N * K), -np.ones(N)]),
            (np.concatenate([np.repeat(n, K), n]), np.concatenate([col.ravel(), n])),
        ),
        shape=(N, n_var),
    )
    data = coo_matrix((-R.ravel(), (np.tile(np.arange(K), N), col.ravel())), shape=(K, n_var))
    rows, rhs = [tdma, data], [np.zeros(N), -Q]

    def cut(seg, V):
        a = flight_power(V, sc) - V * flight_power_slope(V, sc)
        m = seg.size
        rows.append(
            coo_matrix(
                (
                    np.concatenate([a, -np.ones(m)]),
                    (np.tile(np.arange(m), 2), np.concatenate([seg, N + N * K + seg])),
                ),
                shape=(m, n_var),
            )
        )
        rhs.append(-D[seg] * flight_power_slope(V, sc))

    for V in np.linspace(V_me, sc.V_max, 30):
        cut(n, np.full(N, V))
    bounds = [(d / sc.V_max, None) for d in D] + [(0, None)] * (N * K) + [(None, None)] * N
    for _ in range(rounds):
        res = linprog(
            c, A_ub=vstack(rows).tocsr(), b_ub=np.concatenate(rhs), bounds=bounds, method="highs"
        )
        assert res.status == 0, res.message
        T, tau = res.x[:N], res.x[col]
        upper = float(segment_energy(D, T, sc).sum() + sc.P_c * tau.sum())
        if upper - res.fun <= 1e-9 * upper:
            return res.fun, upper
        cut(n, np.clip(D / T, V_me, sc.V_max))
    return res.fun, upper


def _small_case(Q, seed=3):
    """A 24-segment path through the default scenario with its best-IRS rates [Mbit/s]."""
    sc = Scenario()
    q = np.column_stack([np.linspace(0, 100, 25), 40 + 30 * np.sin(np.linspace(0, 3, 25))])
    q = q * np.minimum(1.0, sc.Delta_max / np.linalg.norm(np.diff(q, axis=0), axis=1).max())
    q[0] = sc.q_0
    R, _ = lowcomplexity_speed.best_irs_rates(link_gains(sc), sc, q)
    D = np.linalg.norm(np.diff(q, axis=0), axis=1)
    return sc, D, R, np.asarray(Q, float)


@pytest.mark.parametrize(
    "Q",
    [
        [0.5, 0.5, 0.5],  # slack: every segment at about V_e, data on the best segments
        [3.0, 1.0, 2.0],  # binding: slower where the rates are high
        [40.0, 5.0, 25.0],  # far beyond the path's reach at V_me: loiters at the best segments
    ],
)
def test_fixed_path_solve_matches_an_lp_of_the_primal(Q):
    """The dual Newton solve and the cutting-plane LP of the primal (independent: another
    method, another formulation, another solver) bracket the same optimum: each one's plan
    is no cheaper than the other's lower bound, and the two plans agree to 1e-5."""
    sc, D, R, Q = _small_case(Q)
    plan = solve_fixed_path(SpeedModel(sc), D, R, Q)
    lo, up = _lp_reference(sc, D, R, Q)
    assert plan.status == "optimal"
    assert plan.lower_j <= plan.upper_j
    assert plan.gap <= 1e-5
    assert plan.upper_j >= lo * (1 - 1e-9) and up >= plan.lower_j * (1 - 1e-9)
    assert plan.upper_j == pytest.approx(up, rel=1e-5)
    # the plan itself is feasible for the fixed-path problem and costs what it says
    assert np.all(plan.tau >= 0) and np.all(plan.tau.sum(axis=1) <= plan.T * (1 + 1e-12))
    assert np.all(plan.T >= D / sc.V_max * (1 - 1e-12))
    assert np.all(np.einsum("nk,nk->k", plan.tau, R) >= Q * (1 - 1e-12))
    cost = float(segment_energy(D, plan.T, sc).sum() + sc.P_c * plan.tau.sum())
    assert cost == pytest.approx(plan.upper_j, rel=1e-12)


def test_fixed_path_solve_refuses_a_ue_without_rate():
    """A UE with data to get and no positive rate on the path: "infeasible", no plan."""
    sc, D, R, Q = _small_case([1.0, 1.0, 1.0])
    R[:, 1] = 0.0
    plan = solve_fixed_path(SpeedModel(sc), D, R, Q)
    assert plan.status == "infeasible" and not np.isfinite(plan.upper_j)


def test_the_envelope_is_below_the_segment_energy_and_equal_above_V_me():
    """h-tilde(T) = T P(max(D/T, V_me)) <= T P(D/T), with equality at D/T >= V_me."""
    sc = Scenario()
    V_me = max_endurance_speed(sc)
    T = np.linspace(0.04, 2.0, 200)
    h = T * flight_power(1.0 / T, sc)
    env = segment_energy(1.0, T, sc)
    assert np.all(env <= h * (1 + 1e-15))
    fast = 1.0 / T >= V_me
    assert np.allclose(env[fast], h[fast], rtol=1e-15)
    assert np.all(env[~fast] < h[~fast])
    assert np.all(np.diff(env, 2) >= -1e-9)  # convex on the grid


def test_compass_search_finds_an_interior_and_a_corner_minimum():
    """The search reaches an interior minimum to its last step, stops at a corner minimum,
    never leaves [0, 1]^K, and says when the evaluation bound stopped it."""
    seen = []

    def f(x):
        seen.append(np.array(x))
        return float(np.sum((x - np.array([0.3, 0.8])) ** 2))

    path, n, exhausted = lowcomplexity_speed.compass_search(f, [1.0, 0.0], max_evaluations=100)
    assert not exhausted and n == len(seen)
    assert np.all(np.abs(path[-1] - [0.3, 0.8]) <= lowcomplexity_speed.G_STEP_MIN)
    assert all(np.all((0 <= x) & (x <= 1)) for x in seen)
    assert [f(x) for x in path] == sorted((f(x) for x in path), reverse=True)  # only moves down
    corner, _, _ = lowcomplexity_speed.compass_search(lambda x: float(x.sum()), [0.5, 0.5], 100)
    assert np.array_equal(corner[-1], [0.0, 0.0])
    _, n, exhausted = lowcomplexity_speed.compass_search(f, [1.0, 0.0], max_evaluations=4)
    assert exhausted and n == 4


def _solve(sc, Q, options=None):
    recs = list(
        lowcomplexity_speed.stage("low_complexity_speed", sc, Q, options or SolverOptions())
    )
    return recs[:-1], recs[-1]


@pytest.mark.parametrize("Q", [10.0, 100.0, 600.0])
def test_plans_are_verified_and_not_above_algorithm_2(Q):
    """On the default scenario: a verified plan of (P7) (matching's rates through eta),
    converged, no more energy than Algorithm 2's at the same Q, the search's iterates
    falling, each one's dual bound below it, and the energy the plan's own."""
    sc = Scenario()
    Qv = np.full(sc.K, Q)
    its, res = _solve(sc, Qv)
    lc = list(lowcomplexity.solve(sc, Qv, SolverOptions()))[-1]
    assert judge_result(res).outcome == CONVERGED and res.feasible
    ok, resid, data = verify(sc, "low_complexity", Qv, res.q_m, res.T_s, res.tau_s, res.eta_s)
    assert ok and np.all(data >= Qv)
    assert res.energy_j == pytest.approx(trajectory_energy(res.q_m, res.T_s, res.tau_s, sc))
    assert res.energy_j <= lc.energy_j * (1 + 1e-6)
    E = [it.energy_j for it in its]
    assert E == sorted(E, reverse=True)
    assert all(it.objective_j <= it.energy_j * (1 + 1e-9) for it in its)
    assert (its[-1].energy_j - its[-1].objective_j) / its[-1].energy_j <= 1e-5
    assert its[-1].g is not None and its[-1].g.shape == (sc.K,)
    assert np.all((0 <= its[-1].g) & (its[-1].g <= 1))


def test_high_q_loiters_at_V_me_and_beats_hovering():
    """At Q = 600 Mbit the UAV does not hover: every segment is flown at V_me or faster
    (loitering back and forth at the slow ones), and
    E_tot is below Algorithm 2's, which hovers at P(0)."""
    sc = Scenario()
    Qv = np.full(sc.K, 600.0)
    _, res = _solve(sc, Qv)
    D = np.linalg.norm(np.diff(res.q_m, axis=0), axis=1)
    V = D / res.T_s
    V_me = max_endurance_speed(sc)
    assert np.all(V >= V_me * (1 - 1e-4))  # the data top-up of realise() slows a few ppm
    assert np.all(D <= sc.Delta_max * (1 + 1e-9))
    assert D.sum() > 2 * 141.42  # far more path than the line: the loiters
    lc = list(lowcomplexity.solve(sc, Qv, SolverOptions()))[-1]
    assert res.energy_j < 0.8 * lc.energy_j


def test_no_irs_single_ue_and_margin():
    """W = 0 (the direct link, eta None, verified as no IRS), K = 1, and chi: planned for
    Q + chi, judged against Q."""
    sc = Scenario(q_I=())
    its, res = _solve(sc, np.full(sc.K, 120.0))
    assert res.eta_s is None and res.feasible
    ok, _, _ = verify(sc, "no_irs", np.full(sc.K, 120.0), res.q_m, res.T_s, res.tau_s)
    assert ok
    one = Scenario(q_U=((40.0, 60.0),))
    _, r1 = _solve(one, np.array([200.0]))
    assert r1.feasible and r1.tau_s.shape[1] == 1
    _, r_chi = _solve(Scenario(), np.full(3, 100.0), SolverOptions(chi_mbit=20.0))
    assert r_chi.feasible and np.all(r_chi.data_mbit >= 120.0 * (1 - 1e-9))


def test_sca_starts_from_its_transmit_points():
    """solver.initial = "low_complexity_speed": the SCA's start goes through the searched
    transmit points and is feasible."""
    from pipeline.solvers.initial import initial_point

    sc = Scenario()
    Qv = np.full(sc.K, 150.0)
    options = SolverOptions(initial="low_complexity_speed")
    found = lowcomplexity_speed.plan(sc, Qv, options)
    best = lowcomplexity_speed.realised_moves(sc, found, Qv, link_gains(sc))[-1][0]
    its, _ = _solve(sc, Qv)
    assert np.array_equal(best.g, its[-1].g)  # the archived result's transmit points
    p = initial_point(sc, "matching", Qv, options, link_gains(sc))
    for k in range(sc.K):
        assert np.min(np.linalg.norm(p.q - best.q_star[k], axis=1)) < 1e-9
    ok, _, _ = verify(sc, "matching", Qv, p.q, p.T, p.tau, p.eta)
    assert ok


def test_study_checks_and_case_identity():
    """Like Algorithm 2: refused with no-fly zones (it ignores them), and the SCA's
    accelerations do not enter its case id (it runs no SCA)."""
    from pipeline.study.assemble import study_from_dict
    from pipeline.study.cases import identity_from_dicts
    from pipeline.study.schema import ConfigError

    with pytest.raises(ConfigError, match="'low_complexity_speed' .* ignores solver.no_fly"):
        study_from_dict(
            {
                "techniques": ["low_complexity_speed"],
                "sweep": {"Q_mbit": [10.0]},
                "solver": {"backend": "cvxpy", "no_fly": [[50.0, 50.0, 5.0]]},
            },
            "t",
            "t.toml",
        )
    sc = Scenario().to_dict()
    plain = SolverOptions().to_dict()
    other = SolverOptions(acceleration="none", coarse_to_fine=1).to_dict()
    same = identity_from_dicts("low_complexity_speed", sc, [10.0] * 3, plain)
    assert same == identity_from_dicts("low_complexity_speed", sc, [10.0] * 3, other)
    sca_only = SolverOptions(max_iterations=7, epsilon=1e-3, N_hover=2, initial="low_complexity")
    assert same == identity_from_dicts("low_complexity_speed", sc, [10.0] * 3, sca_only.to_dict())
    chi = SolverOptions(chi_mbit=5.0).to_dict()
    assert same != identity_from_dicts("low_complexity_speed", sc, [10.0] * 3, chi)
    assert identity_from_dicts("matching", sc, [10.0] * 3, plain) != identity_from_dicts(
        "matching", sc, [10.0] * 3, other
    )


def test_realise_lays_out_the_loiters_it_was_given():
    """realise() keeps the candidate's energy but for the turning points' rates (within
    1e-5), every loiter is an even number of legs of at most Delta_max that come back to
    its start, the path still ends at q_F, and the data is met."""
    sc = Scenario()
    Qv = np.full(sc.K, 300.0)
    best = lowcomplexity_speed.plan(sc, Qv, SolverOptions()).best
    V_me = max_endurance_speed(sc)
    q, T, tau, eta = lowcomplexity_speed.realise(sc, best, V_me, Qv, link_gains(sc))
    E = trajectory_energy(q, T, tau, sc)
    assert best.energy_j <= E <= best.energy_j * (1 + 1e-5)
    D = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert D.max() <= sc.Delta_max * (1 + 1e-12)
    assert np.array_equal(q[-1], np.asarray(sc.q_F, float)) and np.array_equal(q[0], sc.q_0)
    # the candidate's path points are all still there, in order
    idx = [int(np.flatnonzero(np.all(q == p, axis=1))[0]) for p in best.q[[0, -1]]]
    assert idx == [0, len(q) - 1]
    ok, _, _ = verify(sc, "low_complexity", Qv, q, T, tau, eta)
    assert ok
    n_slow = int(np.sum(best.speed.T > segment_lengths_of(best.q) / V_me * (1 + 1e-9)))
    assert n_slow > 0 and len(T) > len(best.speed.T) + 2 * n_slow - 1


def segment_lengths_of(q):
    return np.linalg.norm(np.diff(q, axis=0), axis=1)


def test_a_failed_solve_skips_its_g_but_not_the_papers(monkeypatch):
    """A fixed-path solve that raises makes its g infinitely expensive (the search goes
    on); at the paper's g it fails the case with g and Q in the message."""
    from pipeline.solvers import speedprofile

    real = speedprofile.solve_fixed_path
    calls = []

    def flaky(model, D, R, Q):
        calls.append(1)
        if len(calls) == 2:  # the second candidate: g = 0
            raise FloatingPointError("did not converge")
        return real(model, D, R, Q)

    monkeypatch.setattr(lowcomplexity_speed, "solve_fixed_path", flaky)
    sc = Scenario()
    p = lowcomplexity_speed.plan(sc, np.full(sc.K, 200.0), SolverOptions())
    assert np.isfinite(p.best.energy_j) and len(calls) == p.evaluations
    calls.clear()

    def always(model, D, R, Q):
        raise FloatingPointError("did not converge")

    monkeypatch.setattr(lowcomplexity_speed, "solve_fixed_path", always)
    with pytest.raises(FloatingPointError, match=r"at g = \[.*\] for Q = \[200.0, 200.0, 200.0\]"):
        lowcomplexity_speed.plan(sc, np.full(sc.K, 200.0), SolverOptions())


def test_power_slope_and_paired_rates_agree_with_their_definitions():
    """dP/dV against a central difference of eq. (11); the paired rates are matching's
    entries for the pairs, exactly (the same arithmetic)."""
    from pipeline.model.rate import segment_rates, segment_rates_paired

    sc = Scenario()
    V = np.linspace(0.5, 29.0, 58)
    h = 1e-6
    fd = (flight_power(V + h, sc) - flight_power(V - h, sc)) / (2 * h)
    assert np.allclose(flight_power_slope(V, sc), fd, rtol=1e-6, atol=1e-6)
    q = np.column_stack([np.linspace(0, 100, 41), np.linspace(0, 60, 41)])
    pair = lowcomplexity.pair_irs(sc)
    full = segment_rates(link_gains(sc), sc, q, "matching")
    paired = segment_rates_paired(link_gains(sc), sc, q, pair)
    assert np.array_equal(paired, full[:, pair, np.arange(sc.K)])


def test_a_plan_too_large_for_memory_is_refused_at_load():
    """Its loiters grow with Q / Delta_max: a study whose plan would not fit is refused
    before anything runs, naming the technique and Q."""
    from pipeline.study.assemble import study_from_dict
    from pipeline.study.schema import ConfigError

    with pytest.raises(
        ConfigError, match=r"'low_complexity_speed' at Q = 1e\+06 Mbit: .* limit of 20,000"
    ):
        study_from_dict(
            {
                "techniques": ["low_complexity_speed"],
                "sweep": {"Q_mbit": [1e6]},
                "scenario": {"Delta_max": 0.1},
            },
            "t",
            "t.toml",
        )
    study_from_dict(
        {"techniques": ["low_complexity_speed"], "sweep": {"Q_mbit": [600.0]}}, "t", "t.toml"
    )


def test_a_plan_beyond_the_segment_limit_fails_with_one_line(monkeypatch):
    """Where the load-time estimate falls short, the stage refuses to lay out a plan of more
    than N_MAX segments, naming Q and the limit (the runner records it as failed)."""
    monkeypatch.setattr(lowcomplexity_speed, "N_MAX", 500)
    sc = Scenario()
    with pytest.raises(ValueError, match=r"needs [\d,]+ segments .* more than the limit of 500"):
        list(lowcomplexity_speed.solve(sc, np.full(sc.K, 600.0), SolverOptions()))
