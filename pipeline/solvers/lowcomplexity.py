"""Low complexity algorithm of Sec. IV-C (Algorithm 2), technique ``low_complexity``.

Algorithm 2, by its line numbers:

1. Pair each UE with its closest IRS (horizontal distance; ties go to the lower IRS index).
2. q_hat_k: the largest-rate location of UE k on the segment UE k -- paired IRS, rate through
   that IRS only (the matching rate R-hat_wk).  q_bar_k: the closest point of the toy
   trajectory (the segment q_0 -- q_F) to q_hat_k, i.e. the foot of the perpendicular, clipped
   to the segment.
3. Toy trajectory: q_0 -> q_F at V_e, tau_nk = T_n / K; f_k = delivered_k / Q_k.
4-5. If every f_k >= 1 the toy trajectory is the solution.
7-9. Otherwise q_star_k = q_hat_k + g_k(f) (q_bar_k - q_hat_k) (eq. (76)), the shortest
   open path q_0 -> {q_star_k} -> q_F (TSP), flown at V_e while transmitting, then a hover at
   each q_star_k for the data still missing.

Choices the paper leaves open (documented here):

* Hovering is written as zero-length segments (q[n+1] = q[n], T_n = hover time, the UE served
  alone), so the output has the N-segment form of the SCA techniques and passes
  :func:`pipeline.solvers.feasibility.verify` unchanged.  Channel of segment n at q[n].
* Moving time: a UE gets time on a segment only while its data is still missing at the start
  of the segment (time given to a satisfied UE costs P_c and delivers nothing useful).
  ``equal``: each such UE gets T_n / K (the toy rule); ``best_rate``: the whole segment goes to
  the one with the highest rate there.  A UE keeps its full share on the segment where it
  finishes, so the moving data crosses Q_k with a margin instead of up to rounding.
* The toy solution (all f_k >= 1) uses the toy rule ``equal`` with the same stopping, so at a
  tiny Q its energy is the flight energy 141.42 m x P(V_e)/V_e plus P_c times one segment.
* W = 0 (no IRS at all): no pairing is possible; every rate is the direct link only (the
  no-IRS rate), q_hat_k is the UE itself (the direct rate falls with d_U), the Result has
  eta = None and is verified as ``no_irs``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np
from scipy.optimize import minimize_scalar

from pipeline.model.channel import LinkGains, link_gains
from pipeline.model.power import max_range_speed, segment_lengths, trajectory_energy
from pipeline.model.rate import (
    carrier_technique,
    delivered_mbit,
    segment_rates,
    segment_rates_paired,
)
from pipeline.solvers.feasibility import verify
from pipeline.solvers.path import discretize_path
from pipeline.solvers.tsp import open_path_order
from pipeline.study.outcomes import CLOSED_FORM
from pipeline.study.stage import Iterate, Record, Result

#: g_k(f) of eq. (76), by the name of SolverOptions.g_rule: f [K] -> g [K] in [0, 1].
G_RULES = {"min_f": lambda f: np.minimum(f, 1.0)}  # the paper's g_k(f) = min(f_k, 1)

#: q_hat search: grid points on the UE--IRS segment before the Brent polish [-], and the
#: polish tolerance as a fraction of the segment length [-] (1e-9 of ~7 m: ~1e-8 m).
Q_HAT_GRID = 201
Q_HAT_XATOL = 1e-9


@dataclass(frozen=True)
class Plan:
    """Every intermediate of Algorithm 2 and the final N-segment solution.

    ``pair`` [K] paired IRS index (None if W = 0); ``q_hat``, ``q_bar``, ``q_star`` [K x 2]
    [m]; ``f`` [K] toy fraction [-]; ``g`` [K] [-]; ``order`` [K] TSP visiting order ([] for
    the toy solution); ``toy`` whether the toy trajectory is the solution; ``q`` [(N+1) x 2]
    [m], ``T`` [N] [s], ``tau`` [N x K] [s], ``eta`` [N x W x K] [s] or None (W = 0);
    ``hover_s`` [K] hover time at q_star_k [s]; ``V_e`` [m/s].
    """

    pair: np.ndarray | None
    q_hat: np.ndarray
    q_bar: np.ndarray
    q_star: np.ndarray
    f: np.ndarray
    g: np.ndarray
    order: list
    toy: bool
    q: np.ndarray
    T: np.ndarray
    tau: np.ndarray
    eta: np.ndarray | None
    hover_s: np.ndarray
    V_e: float

    @property
    def technique_for_verify(self) -> str:
        """The rate verify() must use: the paired-IRS rate, or the direct link only if W = 0
        (eta is None; :func:`pipeline.model.rate.carrier_technique`)."""
        return carrier_technique("low_complexity", self.eta)


def pair_irs(sc) -> np.ndarray | None:
    """Step 1: index of the horizontally closest IRS of each UE [K], or None when W = 0."""
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    if q_I.shape[0] == 0:
        return None
    d = np.linalg.norm(np.asarray(sc.q_U, float)[:, None] - q_I[None], axis=2)  # [K, W]
    return np.argmin(d, axis=1)


def paired_rates(g: LinkGains, sc, q, pair) -> np.ndarray:
    """R-hat_{n, pair(k), k} at q[n] for the segments of q [(N+1) x 2] -> [N, K] [Mbit/s].

    The same call as the verification's (model.rate.segment_rates, channel at q[n]), so the
    data accounted here is the data verify() recomputes.  W = 0: the direct link only.
    """
    if pair is None:
        return segment_rates(g.without_irs(), sc, q, "no_irs") / 1e6
    return segment_rates_paired(g, sc, q, pair) / 1e6


def _rate_at(g, sc, pts, pair) -> np.ndarray:
    """Paired rate [Mbit/s] of every UE with the UAV at each point of pts [P x 2] -> [P, K]."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    return paired_rates(g, sc, np.vstack([pts, pts[-1:]]), pair)


def _minus_rate_on_segment(s: float, g, sc, a, b, pair, k: int) -> float:
    """-R_k [Mbit/s] with the UAV at a + s (b - a) [m]: what the q_hat polish minimises."""
    return -_rate_at(g, sc, a + s * (b - a), pair)[0, k]


def find_q_hat(g: LinkGains, sc, pair) -> np.ndarray:
    """Step 2: q_hat_k [K x 2] [m], the largest-rate point on the segment UE k -- IRS pair(k).

    The paired rate along the segment is the sum of a direct-link term that falls and an
    IRS term that rises towards the IRS, so it need not be unimodal: a grid of Q_HAT_GRID
    points finds the best basin, then a bounded Brent search between the grid neighbours
    polishes it to Q_HAT_XATOL of the segment.  W = 0: q_hat_k = q_U_k.
    """
    q_U = np.asarray(sc.q_U, float)
    if pair is None:
        return q_U.copy()
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    out = q_U.copy()
    t = np.linspace(0.0, 1.0, Q_HAT_GRID)
    for k in range(q_U.shape[0]):
        a, b = q_U[k], q_I[pair[k]]
        if np.linalg.norm(b - a) == 0.0:
            continue
        R = _rate_at(g, sc, a + t[:, None] * (b - a), pair)[:, k]
        i = int(np.argmax(R))
        lo, hi = t[max(i - 1, 0)], t[min(i + 1, t.size - 1)]
        r = minimize_scalar(
            _minus_rate_on_segment,
            bounds=(lo, hi),
            args=(g, sc, a, b, pair, k),
            method="bounded",
            options={"xatol": Q_HAT_XATOL},
        )
        best = float(r.x) if -r.fun > R[i] else float(t[i])
        out[k] = a + best * (b - a)
    return out


def find_q_bar(q_hat, q_0, q_F) -> np.ndarray:
    """Step 2: q_bar_k [K x 2] [m], the closest point of the toy segment q_0 -- q_F to q_hat_k.

    The paper's "landing a vertical line on the toy trajectory": the perpendicular foot,
    clipped to the segment so q_star never leaves the span of the trajectory it bends.
    """
    q_0 = np.asarray(q_0, float)
    d = np.asarray(q_F, float) - q_0
    L2 = float(d @ d)
    if L2 == 0.0:
        return np.broadcast_to(q_0, np.shape(q_hat)).copy()
    s = np.clip((np.asarray(q_hat, float) - q_0) @ d / L2, 0.0, 1.0)
    return q_0 + s[:, None] * d


def moving_shares(R, T, Q, rule: str) -> tuple[np.ndarray, np.ndarray]:
    """Transmit times while moving, tau [N x K] [s], and the data they deliver [K] [Mbit].

    R [N x K] paired rates [Mbit/s], T [N] [s], Q [K] [Mbit].  A UE is served on segment n
    only if its data is still missing at the start of n: ``equal`` gives each such UE
    T_n / K (the toy rule), ``best_rate`` gives T_n to the one with the highest R_nk.
    Q = inf gives the toy trajectory's unconditional equal shares.
    """
    N, K = R.shape
    tau = np.zeros((N, K))
    got = np.zeros(K)
    for n in range(N):
        need = got < Q
        if not need.any():
            break
        if rule == "equal":
            tau[n, need] = T[n] / K
        elif rule == "best_rate":
            tau[n, int(np.argmax(np.where(need, R[n], -np.inf)))] = T[n]
        else:
            raise ValueError(f"moving_share must be 'equal' or 'best_rate', got {rule!r}")
        got += tau[n] * R[n]
    return tau, got


def eta_on(tau, irs, W: int) -> np.ndarray | None:
    """eta [N x W x K] [s]: all of tau_nk on one IRS, ``irs`` [K] (the pairing) or [N x K]
    (one per segment), which meets (P7)'s matching constraint sum_w eta_nwk <= tau_nk with
    equality; None when ``irs`` is None (W = 0: no IRS to carry it)."""
    if irs is None:
        return None
    N, K = tau.shape
    eta = np.zeros((N, W, K))
    w = np.broadcast_to(np.asarray(irs), (N, K))
    eta[np.arange(N)[:, None], w, np.arange(K)[None, :]] = tau
    return eta


def toy_fractions(sc, Q, options, gains: LinkGains, pair):
    """Step 3, the toy scenario: the line q_0 -> q_F at V_e with equal shares on every
    segment.  Returns its path q [(N+1) x 2] [m], T [N] [s], paired rates R [N x K]
    [Mbit/s], the fractions f_k = delivered_k / Q_k [K] [-] and g_k(f) [K] [-]
    (``options.g_rule``, eq. (76))."""
    q_toy, _ = discretize_path([sc.q_0, sc.q_F], sc.Delta_max)
    T_toy = segment_lengths(q_toy) / max_range_speed(sc)
    R_toy = paired_rates(gains, sc, q_toy, pair)
    _, got_toy = moving_shares(R_toy, T_toy, np.full(sc.K, np.inf), "equal")
    f = got_toy / Q
    return q_toy, T_toy, R_toy, f, G_RULES[options.g_rule](f)


def tour(sc, q_star, options):
    """Step 8: the shortest open path q_0 -> {q_star_k} -> q_F (solvers/tsp.py) and its
    discretization into segments of at most Delta_max: the order [K], the path
    [(N+1) x 2] [m] and the row of each waypoint in it [K + 2]."""
    order = open_path_order(sc.q_0, q_star, sc.q_F, exact_up_to=options.tsp_heuristic_above)
    q, at = discretize_path(
        np.vstack([np.asarray(sc.q_0, float), q_star[order], np.asarray(sc.q_F, float)]),
        sc.Delta_max,
    )
    return order, q, at


def plan(sc, Q_mbit, options, gains: LinkGains | None = None) -> Plan:
    """Algorithm 2 for per-UE data constraints Q_mbit [K] [Mbit]; see the module docstring."""
    g = gains or link_gains(sc)
    Q = np.asarray(Q_mbit, float).reshape(-1)
    K, W = sc.K, sc.W
    if Q.shape != (K,):
        raise ValueError(f"Q_mbit has {Q.size} entries; the scenario has K = {K} UEs")
    q_0, q_F = np.asarray(sc.q_0, float), np.asarray(sc.q_F, float)
    V_e = max_range_speed(sc)
    pair = pair_irs(sc)
    q_hat = find_q_hat(g, sc, pair)
    q_bar = find_q_bar(q_hat, q_0, q_F)

    # step 3: the toy scenario, equal shares on every segment
    q_toy, T_toy, R_toy, f, gk = toy_fractions(sc, Q, options, g, pair)
    q_star = q_hat + gk[:, None] * (q_bar - q_hat)  # step 7, eq. (76)
    if np.all(f >= 1.0):  # steps 4-5
        tau, _ = moving_shares(R_toy, T_toy, Q, "equal")
        return Plan(
            pair,
            q_hat,
            q_bar,
            q_star,
            f,
            gk,
            [],
            True,
            q_toy,
            T_toy,
            tau,
            eta_on(tau, pair, W),
            np.zeros(K),
            V_e,
        )

    # step 8: the shortest open path through the transmit locations, flown at V_e
    order, q_mov, at = tour(sc, q_star, options)
    T_mov = segment_lengths(q_mov) / V_e
    R_mov = paired_rates(g, sc, q_mov, pair)
    tau_mov, got = moving_shares(R_mov, T_mov, Q, options.moving_share)

    # hover at q_star_k for the data still missing: a zero-length segment inserted at the
    # row of q_star_k, serving UE k alone at the rate of q_star_k
    R_star = np.diag(_rate_at(g, sc, q_star, pair))  # [K]: UE k at its own q_star_k
    hover = np.where(got < Q, (Q - got) / R_star, 0.0)
    rows = np.array([at[1 + order.index(k)] for k in range(K)])  # row of q_star_k in q_mov
    serve = [k for k in order if hover[k] > 0.0]
    q = np.insert(q_mov, rows[serve], q_star[serve], axis=0)
    seg = np.insert(np.arange(T_mov.size), rows[serve], -1)  # -1 marks a hover segment
    hover_n = {k: n for k, n in zip(serve, np.flatnonzero(seg == -1), strict=True)}
    T = np.zeros(seg.size)
    tau = np.zeros((seg.size, K))
    T[seg >= 0], tau[seg >= 0] = T_mov, tau_mov
    for k, n in hover_n.items():
        T[n] = tau[n, k] = hover[k]
    _exact_data(g, sc, pair, q, T, tau, Q, hover_n)
    hover_s = np.array([T[hover_n[k]] if k in hover_n else 0.0 for k in range(K)])
    return Plan(
        pair,
        q_hat,
        q_bar,
        q_star,
        f,
        gk,
        list(order),
        False,
        q,
        T,
        tau,
        eta_on(tau, pair, W),
        hover_s,
        V_e,
    )


def _exact_data(g, sc, pair, q, T, tau, Q, hover_n) -> None:
    """Make the delivered data (as verify() sums it) >= Q_k exactly, in place.

    The hover time (Q_k - moving data) / R is exact in real arithmetic; in floating point the
    verification's sum can land an ulp or so below Q_k.  Each short UE's hover time grows by
    its recomputed shortfall over the hover rate plus one ulp until no UE is short (in
    practice one or two rounds; the cap only guards against a non-terminating loop).
    """
    R = paired_rates(g, sc, q, pair)
    for _ in range(16):
        eta = eta_on(tau, pair, sc.W)
        data = delivered_mbit(sc, carrier_technique("low_complexity", eta), q, tau, eta, g)
        short = [k for k in hover_n if data[k] < Q[k]]
        if not short:
            return
        for k in short:
            n = hover_n[k]
            T[n] = tau[n, k] = np.nextafter(T[n] + (Q[k] - data[k]) / R[n, k], np.inf)
    raise RuntimeError("hover times did not reach the data constraint in 16 rounds")


def solve(sc, Q_mbit, options) -> Iterator[Record]:
    """Stage ``low_complexity``: one Iterate (iteration 0, the final state) and one Result.

    objective_j = energy_j = E_tot of (q, T, tau) [J] (model.power.trajectory_energy);
    feasibility, residuals and delivered data from verify() against (P6), with the no-fly
    zones of ``options`` (the study checks refuse them with this technique; a plan is still judged
    against every constraint it was given).  The plan is made
    for Q + chi (``options.chi_mbit``, the data margin of Sec. III-B, as the SCA techniques
    plan it) and judged against Q.
    """
    t0 = time.perf_counter()
    g = link_gains(sc)
    p = plan(sc, np.asarray(Q_mbit, float) + np.asarray(options.chi_mbit, float), options, g)
    energy = trajectory_energy(p.q, p.T, p.tau, sc)
    feasible, residuals, data = verify(
        sc, p.technique_for_verify, Q_mbit, p.q, p.T, p.tau, p.eta, g, no_fly=options.no_fly
    )
    wall = time.perf_counter() - t0
    status = CLOSED_FORM
    yield Iterate(
        iteration=0,
        q_m=p.q,
        T_s=p.T,
        tau_s=p.tau,
        eta_s=p.eta,
        A=None,
        objective_j=energy,
        energy_j=energy,
        solver_status=status,
        solve_time_s=wall,
        build_time_s=0.0,
    )
    yield Result(
        technique="low_complexity",
        Q_mbit=np.asarray(Q_mbit, float),
        energy_j=energy,
        q_m=p.q,
        T_s=p.T,
        tau_s=p.tau,
        eta_s=p.eta,
        data_mbit=data,
        feasible=feasible,
        converged=True,
        iterations=0,
        status=status,
        wall_time_s=wall,
        residuals=residuals,
    )


def stage(technique: str, sc, Q_mbit, options) -> Iterator[Record]:
    """The registry's entry point (:mod:`pipeline.study.techniques`): :func:`solve`."""
    return solve(sc, Q_mbit, options)
