"""Low complexity technique (Sec. IV-C, Algorithm 2): pipeline.solvers.lowcomplexity."""

import dataclasses

import numpy as np
import pytest

from pipeline.model.channel import distances, link_gains
from pipeline.model.power import flight_power, max_endurance_speed, segment_lengths
from pipeline.model.rate import rate_matching
from pipeline.solvers import stage
from pipeline.solvers.feasibility import verify
from pipeline.solvers.lowcomplexity import (
    find_q_bar,
    moving_shares,
    pair_irs,
    paired_rates,
    plan,
    solve,
)
from pipeline.study.schema import Scenario, SolverOptions
from pipeline.study.stage import Iterate, Result

SC = Scenario()
RULES = ("equal", "best_rate")
Q_SWEEP = (1e-3, 1.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 1e4)  # per UE [Mbit]


def run(sc, Q, rule="best_rate", **opts):
    recs = list(solve(sc, np.full(sc.K, Q, float), SolverOptions(moving_share=rule, **opts)))
    return recs


def hover_rows(q, T):
    """Segments of zero length with positive time: the hover segments."""
    return np.flatnonzero((segment_lengths(q) == 0.0) & (T > 0.0))


# ------------------------------------------------------------------ contract and verification


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("Q", Q_SWEEP)
def test_every_result_verifies_and_delivers_Q_exactly(Q, rule):
    it, res = run(SC, Q, rule)
    assert isinstance(it, Iterate) and isinstance(res, Result)
    assert it.iteration == 0 and it.A is None and it.solver_status == "closed_form"
    assert it.objective_j == it.energy_j == res.energy_j
    assert res.technique == "low_complexity" and res.converged and res.iterations == 0
    assert res.feasible, res.residuals
    # bitwise >= : hover times come from the missing data over the hover rate (no tolerance)
    assert np.all(res.data_mbit >= res.Q_mbit), res.data_mbit - res.Q_mbit
    # the N-segment form of the SCA techniques
    N = res.T_s.size
    assert res.q_m.shape == (N + 1, 2) and res.tau_s.shape == (N, SC.K)
    assert res.eta_s.shape == (N, SC.W, SC.K)
    np.testing.assert_array_equal(res.q_m[0], SC.q_0)
    np.testing.assert_array_equal(res.q_m[-1], SC.q_F)
    # eta sits on the paired IRS only and equals tau there
    pair = pair_irs(SC)
    np.testing.assert_array_equal(res.eta_s.sum(axis=1), res.tau_s)
    mask = np.zeros((SC.W, SC.K), bool)
    mask[pair, np.arange(SC.K)] = True
    assert not np.any(res.eta_s[:, ~mask])
    # moving segments are flown at V_e; hover segments serve one UE for their whole time
    D = segment_lengths(res.q_m)
    moving = D > 0
    V_e = plan(SC, np.full(SC.K, Q), SolverOptions(moving_share=rule)).V_e
    np.testing.assert_allclose(D[moving] / res.T_s[moving], V_e, rtol=1e-12)
    for n in hover_rows(res.q_m, res.T_s):
        assert np.count_nonzero(res.tau_s[n]) == 1 and res.tau_s[n].sum() == res.T_s[n]


def test_dispatcher_runs_the_technique():
    recs = list(stage("low_complexity", SC, [1.0] * SC.K, SolverOptions()))
    assert [type(r) for r in recs] == [Iterate, Result]
    assert recs[-1].technique == "low_complexity"


# ------------------------------------------------------------------ tiny Q: the toy trajectory


def test_tiny_Q_is_the_straight_line_at_V_e():
    it, res = run(SC, 1e-3)
    p = plan(SC, [1e-3] * SC.K, SolverOptions())
    assert p.toy and np.all(p.f >= 1.0) and p.order == []
    q = res.q_m
    d = np.subtract(SC.q_F, SC.q_0)
    cross = d[0] * (q[:, 1] - SC.q_0[1]) - d[1] * (q[:, 0] - SC.q_0[0])
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    assert np.all(segment_lengths(q) <= SC.Delta_max)
    L = float(np.hypot(*d))
    # flight energy L P(V_e)/V_e exactly, plus P_c for the transmit time actually used
    expected = L * float(flight_power(p.V_e, SC)) / p.V_e + SC.P_c * res.tau_s.sum()
    assert res.energy_j == pytest.approx(expected, rel=1e-12)
    # docs/design.md section 2: 141.42 m x 8.83 J/m ~ 1249 J.  8.83 J/m is rounded to
    # 3 significant figures (+-0.005 J/m x 141.42 m = +-0.71 J), so tolerance 1 J.
    assert res.energy_j == pytest.approx(141.42 * 8.83, abs=1.0)
    # only the UEs' first segment is used: at most P_c x one segment time
    assert SC.P_c * res.tau_s.sum() <= SC.P_c * res.T_s[0] + 1e-15


def test_toy_branch_switch_at_f_equal_one():
    base = plan(SC, [1.0] * SC.K, SolverOptions())
    delivered = base.f * 1.0  # toy data per UE [Mbit], f_k Q_k with Q_k = 1
    # f is data / Q, so it scales as 1 / Q
    p30 = plan(SC, [30.0] * SC.K, SolverOptions())
    np.testing.assert_allclose(p30.f * 30.0, delivered, rtol=1e-12)
    Q_switch = float(delivered.min())
    assert plan(SC, [Q_switch * (1 - 1e-9)] * SC.K, SolverOptions()).toy
    assert not plan(SC, [Q_switch * (1 + 1e-9)] * SC.K, SolverOptions()).toy


# ------------------------------------------------------------------ large Q: hover points


def test_large_Q_hovers_on_the_ue_irs_segments():
    Q = 1e5
    it, res = run(SC, Q)
    p = plan(SC, [Q] * SC.K, SolverOptions())
    assert not p.toy
    np.testing.assert_allclose(p.g, np.minimum(p.f, 1.0), rtol=0, atol=0)  # g = min(f, 1)
    assert np.all(p.f < 1e-3)
    q_U, q_I = np.asarray(SC.q_U), np.asarray(SC.q_I)[p.pair]
    # q_hat on the segment UE -- paired IRS
    u = q_I - q_U
    s = np.einsum("kc,kc->k", p.q_hat - q_U, u) / np.einsum("kc,kc->k", u, u)
    assert np.all((s >= 0) & (s <= 1))
    np.testing.assert_allclose(q_U + s[:, None] * u, p.q_hat, atol=1e-12)
    # the hover segments sit at q_star, which is q_hat moved by g_k |q_bar - q_hat| -> 0
    H = hover_rows(res.q_m, res.T_s)
    assert H.size == SC.K
    served = [int(np.flatnonzero(res.tau_s[n])[0]) for n in H]
    assert sorted(served) == list(range(SC.K))
    for n, k in zip(H, served, strict=True):
        np.testing.assert_array_equal(res.q_m[n], p.q_star[k])
        off = np.linalg.norm(p.q_star[k] - p.q_hat[k])
        assert off <= p.g[k] * np.linalg.norm(p.q_bar[k] - p.q_hat[k]) * (1 + 1e-12)
        assert off < 0.05  # [m]: f_k ~ 6e-4 times |q_bar - q_hat| ~ 40 m
    # hovering dominates: E ~ P(0) sum_k Q_k / R_k(q_star_k); the flight and moving data are
    # ~0.1 % of the total at this Q, hence rtol 1e-2
    R_star = np.diag(paired_rates(link_gains(SC), SC, np.vstack([p.q_star, p.q_star[:1]]), p.pair))
    hover_energy = float(flight_power(0.0, SC)) * np.sum(Q / R_star)
    assert res.energy_j == pytest.approx(hover_energy, rel=1e-2)


def test_q_hat_is_the_best_point_of_its_segment():
    p = plan(SC, [1e3] * SC.K, SolverOptions())
    g = link_gains(SC)
    t = np.linspace(0, 1, 20001)[:, None]
    for k, w in enumerate(p.pair):
        a, b = np.asarray(SC.q_U[k]), np.asarray(SC.q_I[w])
        pts = np.vstack([a + t * (b - a), p.q_hat[k]])
        R = rate_matching(
            g, distances(pts, SC.q_U, SC.H_A, SC.H_U), distances(pts, SC.q_I, SC.H_A, SC.H_I)
        )[:, w, k]
        # the dense grid (step 3.5e-4 m) cannot beat the Brent-polished point
        assert R[-1] >= R[:-1].max() - 1e-9 * R[-1]


def test_energy_respects_a_lower_bound_of_any_feasible_solution():
    # R-hat falls with each distance, so its value at d_U = H_A - H_U, d_I = H_A - H_I
    # bounds the rate anywhere; any feasible solution needs sum_k Q_k / R_ub of transmit
    # time, flown at no less than the minimum power P(V_me)
    g = link_gains(SC)
    K, W = SC.K, SC.W
    R_ub = (
        rate_matching(g, np.full((1, K), SC.H_A - SC.H_U), np.full((1, W), SC.H_A - SC.H_I)).max()
        / 1e6
    )
    P_min = float(flight_power(max_endurance_speed(SC), SC))
    for Q in (300.0, 1000.0, 1e4):
        E = run(SC, Q)[-1].energy_j
        assert E >= K * Q / R_ub * P_min


# ------------------------------------------------------------------ moving-time rules


def test_moving_shares_rules_and_satisfied_ue_gets_no_time():
    R = np.array([[10.0, 1.0], [10.0, 2.0], [10.0, 3.0], [1.0, 3.0]])  # [Mbit/s]
    T = np.ones(4)
    tau, got = moving_shares(R, T, np.array([12.0, 100.0]), "best_rate")
    # UE 0 (best rate) takes segments 0-1 until 20 >= 12, then UE 1 gets the rest
    np.testing.assert_array_equal(tau, [[1, 0], [1, 0], [0, 1], [0, 1]])
    np.testing.assert_array_equal(got, [20.0, 6.0])
    tau, got = moving_shares(R, T, np.array([6.0, 100.0]), "equal")
    np.testing.assert_array_equal(tau, [[0.5, 0.5], [0.5, 0.5], [0, 0.5], [0, 0.5]])
    np.testing.assert_array_equal(got, [10.0, 4.5])
    tau, got = moving_shares(R, T, np.array([1.0, 0.5]), "equal")
    assert tau[0].all() and not tau[1:].any()  # everyone satisfied after segment 0
    np.testing.assert_array_equal(got, [5.0, 0.5])


def test_best_rate_default_is_the_better_rule_on_the_default_scenario():
    # the comparison that chose the default (SolverOptions.moving_share)
    assert SolverOptions().moving_share == "best_rate"
    for Q in (100.0, 300.0, 1000.0):
        assert run(SC, Q, "best_rate")[-1].energy_j <= run(SC, Q, "equal")[-1].energy_j


# ------------------------------------------------------------------ geometry pieces and edge cases


def test_pairing_is_horizontal_closest_with_lower_index_on_ties():
    # UE 2 (70, 10) is 7.07 m from both IRS 2 (65, 5) and IRS 3 (75, 5): the lower index wins
    np.testing.assert_array_equal(pair_irs(SC), [0, 1, 3])
    assert pair_irs(dataclasses.replace(SC, q_I=())) is None


def test_q_bar_is_the_perpendicular_foot_clipped_to_the_toy_segment():
    q_hat = np.array([[0.0, 10.0], [-30.0, -10.0], [150.0, 130.0]])
    np.testing.assert_allclose(find_q_bar(q_hat, (0, 0), (100, 100)), [[5, 5], [0, 0], [100, 100]])
    np.testing.assert_array_equal(find_q_bar(q_hat, (3, 4), (3, 4)), np.tile([3, 4], (3, 1)))


@pytest.mark.parametrize(
    "sc",
    [
        dataclasses.replace(SC, q_I=()),  # W = 0: direct link only
        dataclasses.replace(SC, q_U=((50.0, 20.0),), q_I=((55.0, 25.0),)),  # SISU
        dataclasses.replace(SC, q_U=((50.0, 20.0),), q_I=((50.0, 20.0),)),  # IRS above the UE
        dataclasses.replace(SC, q_U=((50.0, 20.0), (50.0, 20.0))),  # coincident UEs
        dataclasses.replace(SC, q_F=SC.q_0),  # closed tour: no toy trajectory
    ],
    ids=["W0", "SISU", "IRS_on_UE", "coincident_UEs", "q0_eq_qF"],
)
@pytest.mark.parametrize("Q", (1e-3, 500.0))
def test_edge_scenarios_verify(sc, Q):
    res = run(sc, Q)[-1]
    technique = "no_irs" if sc.W == 0 else "low_complexity"
    ok, residuals, data = verify(sc, technique, res.Q_mbit, res.q_m, res.T_s, res.tau_s, res.eta_s)
    assert ok and res.feasible, residuals
    assert np.all(res.data_mbit >= res.Q_mbit)
    if sc.W == 0:
        assert res.eta_s is None
        np.testing.assert_array_equal(plan(sc, [Q] * sc.K, SolverOptions()).q_hat, sc.q_U)


def test_the_data_margin_chi_is_planned_and_q_is_judged():
    """solver.chi_mbit (Sec. III-B) makes Algorithm 2 plan for Q + chi, as it does the SCA;
    the result is judged against Q (feasible) and delivers Q + chi in closed form."""
    sc, Q = Scenario(), np.full(3, 100.0)
    base = list(stage("low_complexity", sc, Q, SolverOptions()))[-1]
    more = list(stage("low_complexity", sc, Q, SolverOptions(chi_mbit=20.0)))[-1]
    assert more.feasible and np.allclose(more.Q_mbit, Q)
    np.testing.assert_allclose(more.data_mbit, Q + 20.0, rtol=1e-9)
    assert more.energy_j > base.energy_j


def test_a_plan_through_a_no_fly_zone_it_was_given_is_not_feasible():
    """Before: low complexity verified its plan without the zones; a zone on the
    straight line q_0 -> q_F (which its plan flies at Q = 10) is now a failed check."""
    sc = Scenario()
    opts = SolverOptions(no_fly=((50.0, 50.0, 10.0),))
    recs = list(stage("low_complexity", sc, np.full(3, 10.0), opts))
    res = recs[-1]
    assert isinstance(res, Result) and not res.feasible
    assert res.residuals["no_fly_m"] > 9.0  # the path passes through the centre
    plain = list(stage("low_complexity", sc, np.full(3, 10.0), SolverOptions()))[-1]
    assert plain.feasible and "no_fly_m" not in plain.residuals
