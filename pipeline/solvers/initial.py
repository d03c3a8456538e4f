"""Initial points of the SCA (Algorithm 1), by ``solver.initial``.

``paper`` (Sec. V): "hover and transmit at the UE locations".  The UAV visits the UEs in the
shortest open-path order q_0 -> UEs -> q_F (tsp.py), flies at V_e and transmits on every
flying segment with equal time shares, then hovers above each UE as long as needed to finish
that UE's data.

``low_complexity``: Algorithm 2's plan for the same case (solvers/lowcomplexity.plan): its
transmit points q_star_k in its TSP order, and its hover times, resampled onto the N
segments of the paper's start (the same N, so both starts solve problems of one size), then
made feasible for the technique the same way: hover at q_star_k longer where the
technique's own rates leave data missing.

``low_complexity_speed``: the same through the transmit points q_star_k of the optimised
variant (solvers/lowcomplexity_speed.py: its best g, its TSP order), hovering at each as
long as the technique's rates need; its speed profile and loiters do not fit N segments and
are not carried over.  Where its plan is the toy line (no transmit points), Algorithm 2's.

``paper`` is the default.  Measured on the 27 SCA cases of fig7 (``python -m pipeline bench
--initial``, contended machine): the warm start took 814 SCA iterations in all against 833
(-2.3 %), 587 s against 581 s of wall time, and its energies lay within -0.013 % ... +0.25 %
of the paper start's (worst: no IRS at Q = 100 Mbit, 2405.58 J against 2399.54 J).  The
rule for making it the default (no energy worse by more than 0.1 %, at least 25 % fewer
iterations) fails on both counts: Algorithm 2's plan shortens the straight-line cases
(3 iterations instead of 5) but not the long ones, where most iterations are spent.

With ``solver.no_fly`` either start hovers beside a UE that a zone covers and flies around
the zones (solvers/detour.py), so that it meets the cvxpy backend's restriction.

Either point is feasible for (P2)/(P5)/(P7) (sca.solve verifies it like any iterate), so
every SCA iterate stays feasible, and every slack A^(0) is positive so that no segment is
excluded from the first-order bound A-tilde (a segment with A^(0) = 0 would stay at zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.channel import link_gains
from pipeline.model.power import max_range_speed, segment_lengths
from pipeline.model.rate import delivered_mbit, segment_rates
from pipeline.solvers import detour, lowcomplexity_speed
from pipeline.solvers.lowcomplexity import plan
from pipeline.solvers.path import discretize_path
from pipeline.solvers.tsp import open_path_order

# Each hover segment flies at least this long [s]: a segment with T = 0 and y = 0 could never
# grow again (Y-tilde = 0 forces T = 0), so hover segments start alive and the SCA shrinks
# the ones it does not need.
T_HOVER_MIN = 0.05
# In a hover segment above UE k, this share of the time goes to the other UEs, so that their
# slacks A there start positive and the SCA may re-allocate that segment's time.
HOVER_SHARE_OTHERS = 0.1


@dataclass(frozen=True)
class Point:
    """A primal point of (P4)/(P6): q [(N+1) x 2] [m], T [N] [s], tau [N x K] [s],
    eta [N x W x K] [s] (matching only)."""

    q: np.ndarray
    T: np.ndarray
    tau: np.ndarray
    eta: np.ndarray | None


def with_feasible_times(sc, q, T, tau, eta=None) -> Point:
    """The point (q, T, tau, eta) with its times made to meet the linear constraints of
    (P4)/(P6) exactly: negatives clipped to 0, tau_nk raised to sum_w eta_nwk ((P7) eq.
    (72)), then T_n to max(T_n, sum_k tau_nk (eq. (52)), Delta_n / V_max (eq. (27))).
    Raising times never lowers the data delivered.  q [(N+1) x 2] [m]; times [s]."""
    tau = np.maximum(tau, 0.0)
    if eta is not None:
        eta = np.maximum(eta, 0.0)
        tau = np.maximum(tau, eta.sum(axis=1))
    T = np.maximum.reduce([np.asarray(T, float), tau.sum(axis=1), segment_lengths(q) / sc.V_max])
    return Point(q, T, tau, eta)


def with_data(sc, technique: str, p: Point, Q_mbit, gains) -> Point:
    """``p`` made feasible for (P1)/(P4)/(P6), given segments within their bounds and the
    endpoints q_0, q_F (an extrapolated point after solvers/extrapolate._retract, a merged
    point of solvers/coarse.py, a solved point short of Q by the solver's tolerance).
    Each UE k's data-carrying times (tau_k, or eta_.k in matching) are scaled by
    Q_k / data_k when that is above 1 (eq. (28)/(73)), then :func:`with_feasible_times`
    raises tau to sum_w eta and T to the TDMA sum and Delta_n / V_max (eq. (27)): raising
    times never lowers the data delivered."""
    tau = np.maximum(p.tau, 0.0)
    eta = None if p.eta is None else np.maximum(p.eta, 0.0)
    data = delivered_mbit(sc, technique, p.q, tau, eta, gains)
    Q = np.asarray(Q_mbit, float)
    scale = np.maximum(1.0, Q / np.maximum(data, 1e-300)) * (1.0 + 1e-9)
    return with_feasible_times(sc, p.q, p.T, tau * scale, None if eta is None else eta * scale)


#: the warm start's time share that every UE gets on every segment with time [-]: a
#: plan's tau_nk = 0 would keep A_nk = 0 (no first-order growth), so that no UE could be
#: given time where it had none (the paper start's HOVER_SHARE_OTHERS, for a plan)
WARM_SHARE = 0.05
#: each segment of a warm start flies at least this long [s] (cf. T_HOVER_MIN: a segment of
#: T = 0 could never grow again; this one costs about P(0) * 1e-3 s = 0.17 J)
T_WARM_MIN = 1e-3


def warm_start(sc, technique: str, plan, Q_mbit, gains) -> Point:
    """The start of Algorithm 1 from a plan of the same case at other margins (a step of
    the reliability search, pipeline/study/reliability.py): ``plan`` = (q [m], T [s], tau
    [s], eta [s] or None) on its own N segments.  Each segment keeps at least
    :data:`T_WARM_MIN`; each UE's share is mixed with an equal share of the segment,
    tau' = (1 - s) tau + s T / K (s = :data:`WARM_SHARE`; eta likewise over the W IRSs),
    then :func:`with_data` makes it meet ``Q_mbit`` (eq. (28)/(73)) and the linear
    constraints (raising times never lowers the data delivered).  The path is the plan's."""
    q, T, tau = (np.array(a, float) for a in plan[:3])
    eta = None if plan[3] is None else np.array(plan[3], float)
    K = tau.shape[1]
    T = np.maximum(T, T_WARM_MIN)
    tau = (1.0 - WARM_SHARE) * np.maximum(tau, 0.0) + WARM_SHARE * T[:, None] / K
    if eta is not None:
        W = eta.shape[1]
        eta = (1.0 - WARM_SHARE) * np.maximum(eta, 0.0) + WARM_SHARE * T[:, None, None] / (K * W)
        tau = np.maximum(tau, eta.sum(axis=1))
    return with_data(sc, technique, with_feasible_times(sc, q, T, tau, eta), Q_mbit, gains)


def _stops(sc, Q_mbit, options) -> list[tuple[np.ndarray, list[int], np.ndarray | None, str]]:
    """Where the starts of ``options.initial`` hover and in which order: a list of (stops
    [K x 2] [m], order, hover_s [K] [s] or None, what a stop is), the paper's first
    (module docstring)."""
    q_U = np.asarray(sc.q_U, float)
    paper = (q_U, open_path_order(sc.q_0, q_U, sc.q_F, options.tsp_heuristic_above), None, "UE")
    if options.initial == "paper":
        return [paper]

    if options.initial == "low_complexity_speed":
        gains = link_gains(sc)
        found = lowcomplexity_speed.plan(sc, Q_mbit, options, gains)
        best = lowcomplexity_speed.realised_moves(sc, found, Q_mbit, gains)[-1][0]
        if best.q_star is not None:  # else the toy line: Algorithm 2's points, below
            return [paper, (best.q_star, best.order, None, "the transmit point of UE")]
    p = plan(sc, Q_mbit, options)
    order = list(p.order) or open_path_order(sc.q_0, p.q_star, sc.q_F, options.tsp_heuristic_above)
    return [paper, (p.q_star, order, p.hover_s, "the transmit point of UE")]


def initial_point(sc, technique: str, Q_mbit, options, gains) -> Point:
    """The feasible start of Algorithm 1 for ``technique`` with data constraints ``Q_mbit``,
    as ``options.initial`` says (module docstring).

    ``gains`` are the link gains of the technique (p_I = 0 for the no-IRS benchmark).
    """
    starts = _stops(sc, Q_mbit, options)
    paper = hover_and_transmit(sc, technique, Q_mbit, options, gains, *starts[0])
    if options.initial == "paper":
        return paper
    return hover_and_transmit(
        sc, technique, Q_mbit, options, gains, *starts[1], segments=paper.T.size
    )


def check_start(sc, Q_mbit, options) -> None:
    """Raises :class:`pipeline.solvers.detour.NoRoute` (a ValueError) when the start of
    ``options.initial`` cannot go around the no-fly zones ``options.no_fly`` (zones that
    enclose q_0, q_F or a UE): the check the run makes before it writes anything."""
    if not options.no_fly:
        return
    for stops, order, _, name in _stops(sc, Q_mbit, options):
        _waypoints(sc, np.asarray(stops, float), order, options, name)


def _waypoints(sc, stops, order, options, stop_name: str):
    """The polyline q_0 -> stops[order] -> q_F [P x 2] [m] of a start and, for each of those
    K + 2 points, its row in it.  With ``options.no_fly``, a stop within r_safe of a zone's
    centre moves to the nearest point outside (the UAV hovers beside a UE that a zone
    covers) and each leg goes around the zones (solvers/detour.py), so that the start meets
    the cvxpy backend's restriction; :class:`~pipeline.solvers.detour.NoRoute` names the
    point (``stop_name`` k, "UE" or "the transmit point of UE") that cannot be reached."""
    if not options.no_fly:
        wp = np.vstack([sc.q_0, stops[order], sc.q_F])
        return wp, np.arange(len(wp))
    stops = detour.push_out(stops, options.no_fly, sc.Delta_max)
    names = ["q_0"] + [f"{stop_name} {k + 1}" for k in order] + ["q_F"]
    return detour.route(
        np.vstack([sc.q_0, stops[order], sc.q_F]), options.no_fly, sc.Delta_max, names
    )


def hover_and_transmit(
    sc,
    technique: str,
    Q_mbit,
    options,
    gains,
    stops,
    order,
    hover_s=None,
    stop_name="UE",
    segments=None,
) -> Point:
    """Fly q_0 -> stops[order] -> q_F at V_e, transmitting with equal shares, and hover
    N_hover segments at stop k (serving UE k, the others get HOVER_SHARE_OTHERS) for
    ``hover_s[k]`` [s] (default 0), lengthened until every UE has its data ``Q_mbit`` at the
    technique's rates.  ``stops`` [K x 2] [m]; ``segments``: the total N wanted, including
    the K N_hover hover segments (:func:`discretize_path`).  With ``options.no_fly`` the
    path goes around the zones (:func:`_waypoints`)."""
    Q = np.asarray(Q_mbit, float)
    q_U = np.asarray(sc.q_U, float)
    stops = np.asarray(stops, float)
    K = q_U.shape[0]
    W = np.asarray(sc.q_I, float).reshape(-1, 2).shape[0]
    V_e = max_range_speed(sc)
    waypoints, rows = _waypoints(sc, stops, order, options, stop_name)
    moving = None if segments is None else segments - K * options.N_hover
    path, at = discretize_path(waypoints, sc.Delta_max, options.N_headroom, moving)
    at = at[rows]
    # insert N_hover zero-length segments at every UE waypoint
    hover_of = {}  # segment index -> UE k
    pieces, n_seg = [], 0
    for j, k in enumerate(order):
        i = at[j + 1]
        prev = at[j]
        pieces.append(path[prev:i])
        n_seg += i - prev
        pieces.append(np.repeat(path[i : i + 1], options.N_hover, axis=0))
        for h in range(options.N_hover):
            hover_of[n_seg + h] = k
        n_seg += options.N_hover
    pieces.append(path[at[K] :])
    q = np.vstack(pieces)
    N = q.shape[0] - 1
    D = np.linalg.norm(np.diff(q, axis=0), axis=1)
    hover = np.array([n in hover_of for n in range(N)])
    T = np.where(hover, T_HOVER_MIN, D / V_e)
    if hover_s is not None:
        for n, k in hover_of.items():
            T[n] += hover_s[k] / options.N_hover
    share = np.full((N, K), 1.0 / K)
    for n, k in hover_of.items():
        if K > 1:
            share[n, :] = HOVER_SHARE_OTHERS / (K - 1)
            share[n, k] = 1.0 - HOVER_SHARE_OTHERS
        else:
            share[n, k] = 1.0
    R = segment_rates(gains, sc, q, technique) / 1e6  # [Mbit/s], [N,K] or [N,W,K]
    # effective rate of tau_nk: matching splits tau equally over the W IRSs
    R_eff = R.mean(axis=1) if technique == "matching" else R
    tau = T[:, None] * share
    missing = np.maximum(Q - np.einsum("nk,nk->k", tau, R_eff), 0.0)
    for k in range(K):  # hover above UE k until its data is complete (others' shares add more)
        seg = [n for n, kk in hover_of.items() if kk == k]
        per_second = float(np.sum(share[seg, k] * R_eff[seg, k]))  # [Mbit/s] over its segments
        T[seg] += missing[k] * (1.0 + 1e-9) / per_second
    tau = T[:, None] * share
    eta = np.repeat(tau[:, None, :] / W, W, axis=1) if technique == "matching" else None
    return Point(q, T, tau, eta)
