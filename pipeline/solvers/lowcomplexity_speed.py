"""Algorithm 2 with an optimised speed profile and transmit points: technique
``low_complexity_speed``, the two open questions at the end of Sec. V ("optimizing the speed
of UAV for the low data constraint region" and "determining the optimal g_k(f)").

It keeps what makes Algorithm 2 cheap: the closed-form points q_hat_k and q_bar_k
(solvers/lowcomplexity.py, steps 1-2), transmit points q_star_k = q_hat_k + g_k (q_bar_k -
q_hat_k) (eq. (76)), the shortest open path q_0 -> {q_star_k} -> q_F (TSP, re-solved for
every g) discretized into segments of at most Delta_max, and no trajectory SCA.  It
optimises the rest:

1. **Speed and time split on the fixed path** (solvers/speedprofile.py): the durations T_n
   (hovering at the path's points included) and the transmit times tau_nk, to the optimum
   of the fixed-path problem within a certified gap (dual bound, archived per iterate as
   ``objective_j``).
2. **Transmit points**: a compass search (Kolda, Lewis & Torczon, SIAM Review 2003) over g
   in [0, 1]^K with the fixed-path optimum as its objective.  It starts from the best of the
   paper's g_k(f) = min(f_k, 1) (``solver.g_rule``), g = 0 (q_star = q_hat) and g = 1
   (q_star = q_bar); each coordinate is tried at +-step, clipped to [0, 1]; the first move
   that lowers E_tot by more than G_IMPROVE of it is taken, and when none does the step
   halves, from G_STEP_FIRST until it is below G_STEP_MIN; G_MAX_EVALUATIONS bounds the
   fixed-path solves (reaching it: ``not_converged``).  When Algorithm 2's toy trajectory
   already delivers every Q_k (steps 4-5: all f_k >= 1) there is no search: the straight
   line q_0 -> q_F is kept (g = 1), only its speed and time split are optimised.  No other
   path has less flight energy (the line at V_e is the minimum of E over paths); what a
   search could still save is bounded by the line's transmit energy P_c sum tau.

Rate model: (P7)'s matching rates R-hat_nwk (eq. (19) for IRS w alone, channel at q[n]).
On each segment UE k uses the IRS with the highest rate there (eta_{n,w*,k} = tau_nk), a
feasible choice of (P7)'s eta, so the plan is a feasible point of (P7) (with more segments
than N: the hovers are zero-length segments, as in Algorithm 2).  W = 0: the direct link
only (the no-IRS rate), eta None.  The plan is verified as ``low_complexity`` (the matching
rate carried by eta) against the original problem.

Expected order (docs/design.md section 7): E(matching) <= E(low_complexity_speed) <=
E(low_complexity).  The second holds by construction, up to the certified gap: the search
starts from the paper's g on Algorithm 2's path, where Algorithm 2's own plan (V_e, hovers
at q_star_k, the paired IRS) is a feasible point of the fixed-path problem, and it keeps a
move only when E_tot falls.  The first is not guaranteed (the SCA finds a local optimum at
a fixed N); where it fails, the report lists both verified plans, and this plan can start
the SCA (``solver.initial = "low_complexity_speed"``, solvers/initial.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from pipeline.model.channel import LinkGains, link_gains
from pipeline.model.power import (
    max_endurance_speed,
    max_range_speed,
    segment_lengths,
    trajectory_energy,
)
from pipeline.model.rate import carrier_technique, segment_rates
from pipeline.solvers import lowcomplexity
from pipeline.solvers.feasibility import verify
from pipeline.solvers.path import discretize_path
from pipeline.solvers.speedprofile import SpeedModel, SpeedPlan, solve_fixed_path
from pipeline.solvers.tsp import open_path_order
from pipeline.study.outcomes import SEARCHED
from pipeline.study.stage import Iterate, Record, Result

TECHNIQUE = "low_complexity_speed"
#: the compass search's first and last step, and the least improvement it takes [-]
G_STEP_FIRST = 0.125
G_STEP_MIN = 1.0 / 16.0
G_IMPROVE = 1e-6
#: a bound on the fixed-path solves of one case [-]
G_MAX_EVALUATIONS = 100
#: a segment slower than V_me by more than this fraction loiters [-] (below it the loiter
#: would last microseconds)
LOITER_RTOL = 1e-9


@dataclass(frozen=True)
class Candidate:
    """One evaluation of the search: transmit-point weights ``g`` [K] [-], the transmit
    points ``q_star`` [K x 2] [m] (eq. (76); on the toy line, the points nearest the UEs),
    the TSP ``order``, the path ``q`` [(N+1) x 2] [m], each segment's best IRS ``w_best``
    [N x K] (None if W = 0), the rates ``R`` [N x K] [Mbit/s] and the fixed-path optimum."""

    g: np.ndarray
    q_star: np.ndarray
    order: list
    q: np.ndarray
    w_best: np.ndarray | None
    R: np.ndarray
    speed: SpeedPlan

    @property
    def energy_j(self) -> float:
        """The fixed-path optimum's energy (its upper bound) [J]."""
        return self.speed.upper_j


@dataclass(frozen=True)
class Plan:
    """What the search found.  ``moves``: the paper's g's candidate, then every candidate
    the search moved to (the last is the best); ``g_paper`` [K] the paper's g_k(f);
    ``toy``: the toy trajectory sufficed (no search); ``evaluations`` fixed-path solves [-];
    ``exhausted``: G_MAX_EVALUATIONS stopped the search."""

    moves: list
    g_paper: np.ndarray
    toy: bool
    evaluations: int
    exhausted: bool

    @property
    def best(self) -> Candidate:
        return self.moves[-1]


def best_irs_rates(gains: LinkGains, sc, q):
    """Rates [N x K] [Mbit/s] of each UE on each segment of q through its best IRS there,
    and that IRS [N x K] (matching's eq. (19) per IRS, channel at q[n]); W = 0: the direct
    link, index None."""
    if sc.W == 0:
        return segment_rates(gains.without_irs(), sc, q, "no_irs") / 1e6, None
    R = segment_rates(gains, sc, q, "matching") / 1e6  # [N, W, K]
    w = np.argmax(R, axis=1)
    return np.take_along_axis(R, w[:, None, :], axis=1)[:, 0, :], w


class _Objective:
    """g [K] -> the fixed-path optimum on the path through q_star(g), cached by g."""

    def __init__(self, sc, Q, options, gains, q_hat, q_bar):
        self.sc, self.Q, self.options, self.gains = sc, Q, options, gains
        self.q_hat, self.q_bar = q_hat, q_bar
        self.model = SpeedModel(sc)
        self.cache: dict[tuple, Candidate] = {}
        self.best: Candidate | None = None

    def __call__(self, g) -> Candidate:
        g = np.clip(np.asarray(g, float), 0.0, 1.0)
        key = tuple(g)
        if key in self.cache:
            return self.cache[key]
        sc = self.sc
        q_star = self.q_hat + g[:, None] * (self.q_bar - self.q_hat)  # eq. (76)
        order = open_path_order(sc.q_0, q_star, sc.q_F, self.options.tsp_heuristic_above)
        q, _ = discretize_path(np.vstack([sc.q_0, q_star[order], sc.q_F]), sc.Delta_max)
        return self._solve(g, q_star, list(order), q)

    def line(self) -> Candidate:
        """The toy trajectory q_0 -> q_F (g = 1 with every q_star on the line)."""
        sc = self.sc
        q, _ = discretize_path(np.vstack([sc.q_0, sc.q_F]), sc.Delta_max)
        q_star = lowcomplexity.find_q_bar(np.asarray(sc.q_U, float), sc.q_0, sc.q_F)
        return self._solve(np.ones(sc.K), q_star, [], q)

    def _solve(self, g, q_star, order, q) -> Candidate:
        R, w = best_irs_rates(self.gains, self.sc, q)
        speed = solve_fixed_path(self.model, segment_lengths(q), R, self.Q)
        c = Candidate(g, q_star, order, q, w, R, speed)
        self.cache[tuple(g)] = c
        if self.best is None or c.energy_j < self.best.energy_j:
            self.best = c
        return c


def paper_g(sc, Q, options, gains, pair):
    """Algorithm 2's step 3: the toy fractions f_k (the line at V_e, equal shares, the paired
    rate) and g_k(f) (``options.g_rule``) [K] [-]."""
    q_toy, _ = discretize_path([sc.q_0, sc.q_F], sc.Delta_max)
    T_toy = segment_lengths(q_toy) / max_range_speed(sc)
    R_toy = lowcomplexity.paired_rates(gains, sc, q_toy, pair)
    _, got = lowcomplexity.moving_shares(R_toy, T_toy, np.full(sc.K, np.inf), "equal")
    f = got / Q
    return f, lowcomplexity.G_RULES[options.g_rule](f)


def compass_search(f, x0, max_evaluations: int, step: float | None = None):
    """Compass search on [0, 1]^K (module docstring) from ``step`` (default G_STEP_FIRST)
    down to G_STEP_MIN.  ``f`` maps x [K] to a value; returns (the points moved to, x0
    first; evaluations; whether ``max_evaluations`` stopped it)."""
    step = G_STEP_FIRST if step is None else step
    step_min = G_STEP_MIN
    x = np.clip(np.asarray(x0, float), 0.0, 1.0)
    fx = f(x)
    path, seen, evaluations = [x], {tuple(x)}, 1
    while step >= step_min:
        moved = False
        for k in range(x.size):
            for sign in (-1.0, 1.0):
                y = x.copy()
                y[k] = np.clip(y[k] + sign * step, 0.0, 1.0)
                if tuple(y) in seen:
                    continue
                if evaluations >= max_evaluations:
                    return path, evaluations, True
                seen.add(tuple(y))
                fy = f(y)
                evaluations += 1
                if fy < fx - G_IMPROVE * abs(fx):
                    x, fx, moved = y, fy, True
                    path.append(x)
                    break
            if moved:
                break
        if not moved:
            step /= 2.0
    return path, evaluations, False


def plan(sc, Q_mbit, options, gains: LinkGains | None = None) -> Plan:
    """The search of the module docstring for data constraints ``Q_mbit`` [K] [Mbit]."""
    gains = gains or link_gains(sc)
    Q = np.asarray(Q_mbit, float).reshape(-1)
    if Q.shape != (sc.K,):
        raise ValueError(f"Q_mbit has {Q.size} entries; the scenario has K = {sc.K} UEs")
    pair = lowcomplexity.pair_irs(sc)
    f, g0 = paper_g(sc, Q, options, gains, pair)
    if np.all(f >= 1.0):  # Algorithm 2, steps 4-5: the toy trajectory
        objective = _Objective(sc, Q, options, gains, None, None)
        return Plan([objective.line()], g0, True, 1, False)
    q_hat = lowcomplexity.find_q_hat(gains, sc, pair)
    q_bar = lowcomplexity.find_q_bar(q_hat, sc.q_0, sc.q_F)
    objective = _Objective(sc, Q, options, gains, q_hat, q_bar)
    paper = objective(g0)
    starts = [paper, objective(np.zeros(sc.K)), objective(np.ones(sc.K))]
    start = min(starts, key=lambda c: c.energy_j)
    path, _, exhausted = compass_search(
        lambda g: objective(g).energy_j,
        start.g,
        max_evaluations=G_MAX_EVALUATIONS - len(objective.cache) + 1,  # x0 is one of them
    )
    moves = [paper] + [objective(g) for g in path if objective(g) is not paper]
    return Plan(moves, g0, False, len(objective.cache), exhausted)


def realise(sc, c: Candidate, V_me: float, Q, gains):
    """Candidate ``c`` in (P7)'s segment form.  A segment n slower than V_me (T_n > D_n /
    V_me) becomes a loiter and a flight: at q[n] the UAV flies back and forth along the path
    at V_me, V_me (T_n - D_n / V_me) metres in an even number of legs of at most Delta_max
    (so it ends at q[n]; towards whichever neighbouring side has the higher rate for the
    UEs served), then flies segment n at V_me; each piece keeps segment n's time shares.
    eta on each segment's best IRS; data made >= Q exactly by scaling tau_k by
    Q_k / delivered_k where that is above 1 (the turning points' rates differ slightly from
    q[n]'s).  Returns q [(N'+1) x 2] [m], T [N'] [s], tau [N' x K] [s], eta [N' x W x K] [s]
    or None."""
    q, T, tau = c.q, c.speed.T, c.speed.tau
    D = segment_lengths(q)
    t_fly = D / V_me
    slow = np.flatnonzero((D > 0) & (T > t_fly * (1.0 + LOITER_RTOL)))
    share = tau / np.where(T > 0, T, 1.0)[:, None]
    L = V_me * (T[slow] - t_fly[slow])  # loiter distance [m]
    legs = 2 * np.ceil(L / (2.0 * sc.Delta_max)).astype(int)
    ell = L / legs
    u = (q[slow + 1] - q[slow]) / D[slow][:, None]
    ahead, behind = q[slow] + ell[:, None] * u, q[slow] - ell[:, None] * u
    R_a, _ = best_irs_rates(gains, sc, np.vstack([ahead, ahead[-1:]]) if slow.size else q[:1])
    R_b, _ = best_irs_rates(gains, sc, np.vstack([behind, behind[-1:]]) if slow.size else q[:1])
    if slow.size:
        turn = np.where(
            (
                (share[slow] * R_a[: slow.size]).sum(axis=1)
                >= (share[slow] * R_b[: slow.size]).sum(axis=1)
            )[:, None],
            ahead,
            behind,
        )
    pts, times, shares = [q[:1]], [], []
    j = 0
    for n in range(T.size):
        if j < slow.size and slow[j] == n:
            zig = np.empty((legs[j], 2))
            zig[0::2] = turn[j]
            zig[1::2] = q[n]
            pts.append(zig)
            times.append(np.full(legs[j], ell[j] / V_me))
            shares.append(np.repeat(share[n][None, :], legs[j], axis=0))
            times.append(np.array([t_fly[n]]))
            j += 1
        else:
            times.append(np.array([T[n]]))
        shares.append(share[n][None, :])
        pts.append(q[n + 1 : n + 2])
    q_out = np.vstack(pts)
    T_out = np.concatenate([np.asarray(t, float) for t in times])
    tau_out = np.vstack(shares) * T_out[:, None]
    R_out, w_out = best_irs_rates(gains, sc, q_out)
    for _ in range(8):  # one round in practice; rounding may want one ulp more
        data = np.einsum("nk,nk->k", tau_out, R_out)
        if np.all(data >= Q):
            break
        scale = np.where(data < Q, Q / np.maximum(data, 1e-300), 1.0)
        tau_out = tau_out * np.nextafter(scale, np.inf)[None, :]
        T_out = np.maximum(T_out, tau_out.sum(axis=1))
    return q_out, T_out, tau_out, _eta(tau_out, w_out, sc.W)


def _eta(tau, w_best, W: int):
    """eta [N x W x K] [s]: tau_nk on UE k's best IRS of segment n; None when W = 0."""
    if w_best is None:
        return None
    N, K = tau.shape
    eta = np.zeros((N, W, K))
    eta[np.arange(N)[:, None], w_best, np.arange(K)[None, :]] = tau
    return eta


def solve(sc, Q_mbit, options) -> Iterator[Record]:
    """Stage ``low_complexity_speed``: one Iterate per candidate the search moved to
    (iteration 0: the paper's g on Algorithm 2's path, with the optimal speed profile; in
    the toy case the line), each realised and verified; ``objective_j`` is the dual bound of
    its fixed-path problem [J] (its true optimum lies between it and ``energy_j``).  Then one
    Result: the last candidate, verified against (P7) like every stage.  Planned for
    Q + chi (``options.chi_mbit``, Sec. III-B), judged against Q."""
    t0 = time.perf_counter()
    gains = link_gains(sc)
    Q_plan = np.asarray(Q_mbit, float) + options.chi_mbit
    p = plan(sc, Q_plan, options, gains)
    V_me = max_endurance_speed(sc)
    for i, c in enumerate(p.moves):
        q, T, tau, eta = realise(sc, c, V_me, Q_plan, gains)
        energy = trajectory_energy(q, T, tau, sc)
        yield Iterate(
            iteration=i,
            q_m=q,
            T_s=T,
            tau_s=tau,
            eta_s=eta,
            A=None,
            objective_j=c.speed.lower_j,
            energy_j=energy,
            solver_status=SEARCHED,
            solve_time_s=time.perf_counter() - t0,
            build_time_s=0.0,
            g=c.g,
        )
    technique = carrier_technique("low_complexity", eta)
    feasible, residuals, data = verify(
        sc, technique, Q_mbit, q, T, tau, eta, gains, no_fly=options.no_fly
    )
    yield Result(
        technique=TECHNIQUE,
        Q_mbit=np.asarray(Q_mbit, float),
        energy_j=energy,
        q_m=q,
        T_s=T,
        tau_s=tau,
        eta_s=eta,
        data_mbit=data,
        feasible=feasible,
        converged=not p.exhausted,
        iterations=p.evaluations,
        status=SEARCHED,
        wall_time_s=time.perf_counter() - t0,
        residuals=residuals,
    )


def stage(technique: str, sc, Q_mbit, options) -> Iterator[Record]:
    """The registry's entry point (:mod:`pipeline.study.techniques`): :func:`solve`."""
    return solve(sc, Q_mbit, options)
