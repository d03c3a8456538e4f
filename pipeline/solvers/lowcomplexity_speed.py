"""Algorithm 2 with an optimised speed profile and transmit points: technique
``low_complexity_speed``, the two open questions at the end of Sec. V ("optimizing the speed
of UAV for the low data constraint region" and "determining the optimal g_k(f)").

It keeps what makes Algorithm 2 cheap: the closed-form points q_hat_k and q_bar_k
(solvers/lowcomplexity.py, steps 1-2), transmit points q_star_k = q_hat_k + g_k (q_bar_k -
q_hat_k) (eq. (76)), the shortest open path q_0 -> {q_star_k} -> q_F (TSP, re-solved for
every g) discretized into segments of at most Delta_max (``lowcomplexity.tour``), and no
trajectory SCA.  It optimises the rest:

1. **Speed and time split on the fixed path** (solvers/speedprofile.py): the durations T_n
   and the transmit times tau_nk, to the optimum of the fixed-path problem in which the UAV
   may loiter at the path's points, within a certified gap (the dual bound is archived per
   iterate as ``objective_j``).
2. **Transmit points**: a compass search (Kolda, Lewis & Torczon, SIAM Review 2003) over g
   in [0, 1]^K with the fixed-path optimum as its objective.  It starts from the best of the
   paper's g_k(f) = min(f_k, 1) (``solver.g_rule``), g = 0 (q_star = q_hat) and g = 1
   (q_star = q_bar); each coordinate is tried at +-step, clipped to [0, 1]; the first move
   that lowers E_tot by more than G_IMPROVE of it is taken, and when none does the step
   halves, from G_STEP_FIRST until it is below G_STEP_MIN; G_MAX_EVALUATIONS bounds the
   fixed-path solves (reaching it: ``not_converged``).  A g whose fixed-path solve fails is
   skipped (infinite energy); only the paper's g must solve.  When Algorithm 2's toy
   trajectory already delivers every Q_k (steps 4-5: all f_k >= 1) there is no search: the
   straight line q_0 -> q_F is kept, only its speed and time split are optimised.  No path
   has less flight energy than the line at V_e, so a search there could save at most the
   line's transmit energy P_c sum tau (it is in the archive).

Rate model: (P7)'s matching rates R-hat_nwk (eq. (19) for IRS w alone, channel at q[n]).
On each segment UE k uses the IRS with the highest rate there (eta_{n,w*,k} = tau_nk), a
feasible choice of (P7)'s eta, so the plan is a feasible point of (P7), with more segments
than N (the loiters, see :func:`realise`).  W = 0: the direct link only (the no-IRS rate),
eta None.  The result is verified as ``low_complexity`` (the matching rate carried by eta)
against the original problem.

Expected order (docs/design.md section 11): E(matching) <= E(low_complexity_speed) <=
E(low_complexity).  The second holds up to the paper candidate's certified gap and
:func:`realise`'s loss at the loiters' turning points: the search starts from the paper's g
on Algorithm 2's own path, where Algorithm 2's plan (V_e, hovers at q_star_k, the paired
IRS) is a feasible point of the fixed-path problem (but for a q_star_k at q_F, where no
segment starts), and it keeps a move only when E_tot falls.  The first is not guaranteed
(the SCA finds a local optimum at a fixed N); where it fails, the report lists both
verified plans, and this plan's transmit points can start the SCA
(``solver.initial = "low_complexity_speed"``, solvers/initial.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from pipeline.model.channel import LinkGains, link_gains
from pipeline.model.power import (
    max_endurance_speed,
    segment_lengths,
    trajectory_energy,
)
from pipeline.model.rate import carrier_technique, segment_rates
from pipeline.solvers import lowcomplexity
from pipeline.solvers.feasibility import verify
from pipeline.solvers.path import discretize_path
from pipeline.solvers.speedprofile import SpeedModel, SpeedPlan, solve_fixed_path
from pipeline.study.limits import N_MAX
from pipeline.study.outcomes import SEARCHED, UNCERTIFIED
from pipeline.study.stage import Iterate, Record, Result

TECHNIQUE = "low_complexity_speed"
#: the compass search's first and last step, and the least improvement it takes [-]
G_STEP_FIRST = 0.125
G_STEP_MIN = 1.0 / 16.0
G_IMPROVE = 1e-6
#: a bound on the fixed-path solves of one case [-]
G_MAX_EVALUATIONS = 100
#: the largest certified gap of a converged result, (E_tot - dual bound) / E_tot [-]
#: (measured on fig7: at most 3.2e-6, mostly the loiters' turning points)
GAP_ACCEPT = 1e-4
#: a segment slower than V_me by more than this fraction loiters [-] (below it the loiter
#: would last microseconds)
LOITER_RTOL = 1e-9


@dataclass(frozen=True)
class Candidate:
    """One evaluation of the search: transmit-point weights ``g`` [K] [-], the transmit
    points ``q_star`` [K x 2] [m] (eq. (76); None on the toy line), the TSP ``order``, the
    path ``q`` [(N+1) x 2] [m], the fixed-path optimum and the time of its solve [s]."""

    g: np.ndarray
    q_star: np.ndarray | None
    order: list
    q: np.ndarray
    speed: SpeedPlan
    solve_s: float

    @property
    def energy_j(self) -> float:
        """The fixed-path optimum's energy (its upper bound) [J]; inf where it failed."""
        return self.speed.upper_j


@dataclass(frozen=True)
class Plan:
    """What the search found.  ``moves``: the paper's g's candidate, then every candidate
    the search moved to (the last is the best); ``evaluations`` fixed-path solves [-];
    ``exhausted``: G_MAX_EVALUATIONS stopped the search."""

    moves: list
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

    def __call__(self, g, must_solve: bool = False) -> Candidate:
        """The candidate of g; a failed solve is infinite energy, unless ``must_solve``
        (the paper's g), where it raises naming g and Q."""
        g = np.clip(np.asarray(g, float), 0.0, 1.0)
        key = tuple(g)
        if key not in self.cache:
            q_star = self.q_hat + g[:, None] * (self.q_bar - self.q_hat)  # eq. (76)
            order, q, _ = lowcomplexity.tour(self.sc, q_star, self.options)
            self.cache[key] = self._solve(g, q_star, list(order), q, must_solve)
        return self.cache[key]

    def line(self, g) -> Candidate:
        """The toy trajectory q_0 -> q_F (Algorithm 2's steps 4-5), with the paper's g."""
        q, _ = discretize_path([self.sc.q_0, self.sc.q_F], self.sc.Delta_max)
        return self._solve(np.asarray(g, float), None, [], q, True)

    def _solve(self, g, q_star, order, q, must_solve: bool) -> Candidate:
        t0 = time.perf_counter()
        R, _ = best_irs_rates(self.gains, self.sc, q)
        try:
            speed = solve_fixed_path(self.model, segment_lengths(q), R, self.Q)
        except FloatingPointError as e:
            if must_solve:
                raise FloatingPointError(
                    f"the fixed-path solve at g = {np.round(g, 6).tolist()} for Q = "
                    f"{np.round(self.Q, 6).tolist()} Mbit failed: {e}"
                ) from None
            n, K = R.shape
            speed = SpeedPlan(np.zeros(n), np.zeros((n, K)), np.inf, -np.inf, "failed")
        if speed.status == "infeasible" and must_solve:
            raise ValueError(
                f"a UE gets no data on the path at g = {np.round(g, 6).tolist()}: its rate "
                f"is 0 on every segment"
            )
        return Candidate(g, q_star, order, q, speed, time.perf_counter() - t0)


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
    *_, f, g0 = lowcomplexity.toy_fractions(sc, Q, options, gains, pair)
    if np.all(f >= 1.0):  # Algorithm 2, steps 4-5: the toy trajectory
        objective = _Objective(sc, Q, options, gains, None, None)
        return Plan([objective.line(g0)], 1, False)
    q_hat = lowcomplexity.find_q_hat(gains, sc, pair)
    q_bar = lowcomplexity.find_q_bar(q_hat, sc.q_0, sc.q_F)
    objective = _Objective(sc, Q, options, gains, q_hat, q_bar)
    paper = objective(g0, must_solve=True)
    starts = [paper, objective(np.zeros(sc.K)), objective(np.ones(sc.K))]
    start = min(starts, key=lambda c: c.energy_j)
    path, _, exhausted = compass_search(
        lambda g: objective(g).energy_j,
        start.g,
        max_evaluations=G_MAX_EVALUATIONS - len(objective.cache) + 1,  # x0 is one of them
    )
    moves = [paper] + [objective(g) for g in path if objective(g) is not paper]
    return Plan(moves, len(objective.cache), exhausted)


def realise(sc, c: Candidate, V_me: float, Q, gains):
    """Candidate ``c`` in (P7)'s segment form.  A segment n slower than V_me (T_n > D_n /
    V_me) becomes a loiter and a flight: at q[n] the UAV flies back and forth along the path
    at V_me, V_me (T_n - D_n / V_me) metres in an even number of legs of at most Delta_max
    (so it ends at q[n]; towards whichever neighbouring side has the higher rate for the
    UEs served), then flies segment n at V_me; each piece keeps segment n's time shares.
    eta on each segment's best IRS; data made >= Q exactly by scaling tau_k by
    Q_k / delivered_k where that is above 1.  The turning points' rates differ slightly
    from q[n]'s (a loiter sits where the rate peaks, so they are lower), which the scaling
    pays for: the realised E_tot is above the candidate's by a few 1e-6 at the fig7 Q
    (measured up to 3.2e-6 at Q = 600); the archived dual bound still bounds the realised
    plan's distance to the fixed path's optimum.  Returns q [(N'+1) x 2] [m], T [N'] [s],
    tau [N' x K] [s], eta [N' x W x K] [s] or None."""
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
    return q_out, T_out, tau_out, lowcomplexity.eta_on(tau_out, w_out, sc.W)


def solve(sc, Q_mbit, options) -> Iterator[Record]:
    """Stage ``low_complexity_speed``: one Iterate per candidate the search moved to whose
    realised E_tot is below the one before (iteration 0: the paper's g on Algorithm 2's
    path, with the optimal speed profile; in the toy case the line); ``objective_j`` is the
    dual bound of its fixed-path problem [J] (the fixed path's true optimum lies between it
    and ``energy_j``), ``solve_time_s`` the time of its fixed-path solve [s].  Then one
    Result: the last iterate, verified against (P7) like every stage, ``iterations`` its
    number.  Status ``searched``, converged unless the search reached G_MAX_EVALUATIONS
    (``not_converged``); status ``uncertified`` (``solver_stopped``) when its certified gap
    exceeds GAP_ACCEPT.  A plan of more than N_MAX segments (README, Limits) raises.
    Planned for Q + chi (``options.chi_mbit``, Sec. III-B), judged against Q."""
    t0 = time.perf_counter()
    gains = link_gains(sc)
    Q_plan = np.asarray(Q_mbit, float) + np.asarray(options.chi_mbit, float)
    p = plan(sc, Q_plan, options, gains)
    kept = realised_moves(sc, p, Q_plan, gains)
    for i, (c, (q, T, tau, eta), energy) in enumerate(kept):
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
            solve_time_s=c.solve_s,
            build_time_s=0.0,
            g=c.g,
        )
    c, (q, T, tau, eta), energy = kept[-1]
    technique = carrier_technique("low_complexity", eta)
    feasible, residuals, data = verify(
        sc, technique, Q_mbit, q, T, tau, eta, gains, no_fly=options.no_fly
    )
    certified = energy - c.speed.lower_j <= GAP_ACCEPT * energy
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
        converged=certified and not p.exhausted,
        iterations=len(kept) - 1,
        status=SEARCHED if certified else UNCERTIFIED,
        wall_time_s=time.perf_counter() - t0,
        residuals=residuals,
    )


def realised_moves(sc, p: Plan, Q_plan, gains) -> list:
    """The search's moves whose realised E_tot falls, each as (candidate, its realised plan
    (q, T, tau, eta) from :func:`realise`, E_tot [J]): the stage's iterates, the last one
    its result (and the SCA's start, solvers/initial.py).  The first is the paper's g.
    Raises ValueError for a plan of more than N_MAX segments (README, Limits)."""
    V_me = max_endurance_speed(sc)
    kept: list = []
    for c in p.moves:
        segments = realised_segments(sc, c, V_me)
        if segments > N_MAX:
            raise ValueError(
                f"the plan at Q + chi = {np.round(Q_plan, 6).tolist()} Mbit needs {segments:,} "
                f"segments (its loiters at V_me in legs of Delta_max = {sc.Delta_max:g} m), "
                f"more than the limit of {N_MAX:,} (README, Limits)"
            )
        realised = realise(sc, c, V_me, Q_plan, gains)
        energy = trajectory_energy(realised[0], realised[1], realised[2], sc)
        if not kept or energy < kept[-1][2]:
            kept.append((c, realised, energy))
    return kept


def realised_segments(sc, c: Candidate, V_me: float) -> int:
    """How many segments :func:`realise` makes of candidate ``c`` [-]: the path's and an
    even number of loiter legs of at most Delta_max per slow segment."""
    D = segment_lengths(c.q)
    slow = (D > 0) & (c.speed.T > D / V_me * (1.0 + LOITER_RTOL))
    L = V_me * (c.speed.T[slow] - D[slow] / V_me)
    with np.errstate(over="ignore", invalid="ignore"):
        legs = 2.0 * np.ceil(L / (2.0 * sc.Delta_max))
    total = float(D.size + legs.sum())
    return int(total) if np.isfinite(total) and total < 1e18 else 10**18


def stage(technique: str, sc, Q_mbit, options) -> Iterator[Record]:
    """The registry's entry point (:mod:`pipeline.study.techniques`): :func:`solve`."""
    return solve(sc, Q_mbit, options)
