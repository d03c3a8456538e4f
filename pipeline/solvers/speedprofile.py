"""The speed and time split on a fixed path: the inner problem of ``low_complexity_speed``.

With the path q [(N+1) x 2] fixed, the segment lengths D_n and the rates R_nk (channel at
q[n], as every stage and the verification take them) are constants, and (P7) reduces to

    (F)  min  sum_n T_n P(D_n / T_n) + P_c sum_{n,k} tau_nk
         s.t. sum_k tau_nk <= T_n,  sum_n tau_nk R_nk >= Q_k,  T_n >= D_n / V_max,  tau >= 0,

a problem in T [N] and tau [N x K] only: no positions, no distance cones.  Its only
nonconvexity is the segment term T P(D/T), not convex in T where P(V) is not (the induced
power near hover, which the paper lower-bounds by Y-tilde in (P2)).  It is replaced by
h-tilde(T) = T P(max(D/T, V_me)) (model.power.segment_energy): the least energy of a segment
when the UAV may fly more than its length D, convex in T and never above T P(D/T).  It is
what the UAV spends when a segment given more time than D/V_me is flown at V_me, the least
power, the extra distance back and forth at its start (solvers/lowcomplexity_speed.realise;
eq. (11) has no turning cost, and loitering at P(V_me) beats hovering at P(0)).  So the
convex problem is the fixed-path problem in which the UAV may loiter at the path's points:
a relaxation of (F) that the plans realise, its optimum never above (F)'s.

Method: Lagrangian duality in the K data constraints.  For multipliers lambda_k >= 0
[J/Mbit] the Lagrangian separates into N one-dimensional problems: segment n serves the UE
of largest lambda_k R_nk - P_c =: c_n (if positive), and flies at the speed V where
a(V) = P(V) - V P'(V), the marginal energy of one more second on the segment [W], equals
c_n.  a falls from P(V_me) at V_me to a(V_max), so c_n <= P(V_me), i.e. lambda_k <= cap_k
= (P(V_me) + P_c) / max_n R_nk, the price of data loitered at UE k's best segment.  The
dual function

    G(lambda) = sum_k lambda_k Q_k + sum_n min_T [h-tilde_n(T) - c_n(lambda) T]

is concave, and G(lambda) <= the optimum for *every* lambda in the box [0, cap] (weak
duality; convexity not needed): it is the archived ``lower_j``.  G is not smooth (the max
over UEs), so it is maximised in its smoothed form, the max by a log-sum-exp of temperature
mu (the UEs share a segment in softmax proportions), mu lowered by continuation
(SMOOTHING), with a projected Newton method on the box (K x K systems) at each level.  At
the optimum a UE below its cap gets exactly its data (the gradient, Q - data, is zero); a
UE at its cap gets the rest by loitering at its best segment, which costs exactly cap_k per
Mbit.  That primal plan (T, tau) meets every data constraint; its true cost under h-tilde
is the archived ``upper_j``, within (upper - lower) / upper of the fixed path's true
optimum: a bound, not an estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.power import (
    flight_power,
    flight_power_slope,
    max_endurance_speed,
    segment_energy,
)

#: the temperatures mu of the continuation, coarse to fine, as fractions of the value scale
#: (the largest c_n at the start, at least P_c) [-], and the gap [-] below which it stops;
#: above it, it goes on at mu / 10 down to MU_MIN of the scale (the bounds are archived)
SMOOTHING = (0.1, 1e-2, 1e-3, 1e-4, 1e-5)
GAP_RTOL = 1e-6
MU_MIN = 1e-9
#: the start's multipliers: the best dual value among these fractions of the cap [-]
START_FRACTIONS = np.logspace(0.0, -6.0, 13)
#: Newton stops at the last level when every free UE's |Q_k - data_k| <= NEWTON_RTOL Q_k
#: [-], at the coarser levels (which only carry lambda to the next) at LEVEL_RTOL, or when
#: the step cap or a stalled line search stops it (the bounds are computed either way)
NEWTON_RTOL = 1e-9
LEVEL_RTOL = 1e-3
NEWTON_STEPS = 60
#: ... or when Newton's predicted ascent is below DECREMENT_RTOL of the dual's value [-], or
#: when BACKTRACKS halvings of the step found no ascent
DECREMENT_RTOL = 1e-11
BACKTRACKS = 12
#: halvings of the bisection line search that replaces the backtracking where it fails [-]
LINE_BISECTIONS = 40
#: speeds of the table that inverts a(V) before one Newton polish [-]
TABLE_POINTS = 20001


@dataclass(frozen=True)
class SpeedPlan:
    """The speed and time split on a fixed path.

    ``T`` [N] segment durations [s] (loiter time included), ``tau`` [N x K] [s],
    ``upper_j`` the true cost of (T, tau) under h-tilde [J] (what the plan costs before
    solvers/lowcomplexity_speed.realise lays out its loiters), ``lower_j`` the dual bound
    G(lambda) on the fixed path's optimum [J].  ``status``: "optimal", "infeasible" (a UE
    with data to get has no positive rate on the path) or "failed" (set by a caller whose
    solve raised).
    """

    T: np.ndarray
    tau: np.ndarray
    upper_j: float
    lower_j: float
    status: str

    @property
    def gap(self) -> float:
        """(upper - lower) / upper [-]: how far above the true optimum the plan may be."""
        return (self.upper_j - self.lower_j) / max(abs(self.upper_j), 1e-300)


class SpeedModel:
    """The per-second economics of scenario ``sc``'s power model eq. (11): the marginal
    energy a(V) = P(V) - V P'(V) [W] of a second more on a segment flown at V (decreasing
    in V on [V_me, V_max], where P is convex, from P(V_me) to a(V_max)) and its inverse
    V(c) [m/s]; beyond P(V_me) a second more is spent loitering at V_me."""

    def __init__(self, sc):
        self.sc = sc
        self.V_me = max_endurance_speed(sc)
        self.V_max = float(sc.V_max)
        self.P_me = float(flight_power(self.V_me, sc))
        self.P_c = float(sc.P_c)
        V = np.linspace(self.V_max, self.V_me, TABLE_POINTS)  # a(V) increases along it
        self._V = V
        self._a = self.a(V)
        self._P = flight_power(V, sc)
        self._P2 = self.P2(V)
        self.a_min = float(self._a[0])

    def a(self, V):
        """a(V) = P(V) - V P'(V) [W]: the slope of T P(D/T) in T at D/T = V."""
        return flight_power(V, self.sc) - V * flight_power_slope(V, self.sc)

    def P2(self, V):
        """P''(V) [W s^2/m^2], by a central difference of the analytic P'."""
        h = 1e-5
        return (flight_power_slope(V + h, self.sc) - flight_power_slope(V - h, self.sc)) / (2 * h)

    def time(self, D, c, exact: bool = False):
        """Per segment of length D [m] at value c [W]: the minimiser T = D / V(c) of
        h-tilde(T) - c T [s], its derivative dT/dc [s/W] and the minimum [J].  V(c) solves
        a(V) = c, clamped to [V_me, V_max] (c above P(V_me) is the loiter price, met at
        the cap by :func:`_recover`); it is interpolated in a table of TABLE_POINTS speeds
        (an error of second order in the minimum), and ``exact`` polishes it by Newton's
        method on the analytic a(V) (for the dual bound: a minimum evaluated at an
        approximate minimiser is above the true one, and the polish makes the excess of
        second order in the table's error, about 1e-20 of it)."""
        V = np.interp(c, self._a, self._V)
        inside = (c > self.a_min) & (c < self.P_me)
        if exact:
            V = np.where(inside, V - (self.a(V) - c) / (-V * self.P2(V)), V)
            P, P2 = flight_power(V, self.sc), self.P2(V)
        else:
            P, P2 = np.interp(c, self._a, self._P), np.interp(c, self._a, self._P2)
        T = D / V
        dT = np.where(inside, D / (V**3 * P2), 0.0)
        return T, dT, D * (P - c) / V


def _shares(lam, R, P_c, mu):
    """Softmax over {idle, UE 1..K} of (0, lam_k R_nk - P_c) at temperature mu [W]:
    the smoothed value c_n [N] [W] and the shares s [N x K] [-]."""
    z = (lam[None, :] * R - P_c) / mu  # [N, K]
    m = np.maximum(z.max(axis=1), 0.0)
    e = np.exp(z - m[:, None])
    e0 = np.exp(-m)
    tot = e0 + e.sum(axis=1)
    return mu * (m + np.log(tot)), e / tot[:, None]


def caps(model: SpeedModel, R) -> np.ndarray:
    """cap_k = (P(V_me) + P_c) / max_n R_nk [J/Mbit]: the largest lambda_k of the dual's
    domain, the price of data loitered at UE k's best segment."""
    return (model.P_me + model.P_c) / np.maximum(R.max(axis=0), 1e-300)


def dual_bound(model: SpeedModel, D, R, Q, lam, exact: bool = True) -> float:
    """G(lambda') [J] of the module docstring (no smoothing, V(c) polished) at lambda'
    = lambda clipped to the box [0, cap]: a lower bound on the fixed path's optimum
    (``exact`` False: V(c) from the table only, for choosing a start)."""
    lam = np.clip(lam, 0.0, caps(model, R))
    c = np.clip((lam[None, :] * R).max(axis=1) - model.P_c, 0.0, model.P_me)
    _, _, phi = model.time(D, c, exact=exact)
    return float(lam @ Q + phi.sum())


def solve_fixed_path(model: SpeedModel, D, R, Q) -> SpeedPlan:
    """The problem of the module docstring for segment lengths ``D`` [N] [m], rates ``R``
    [N x K] [Mbit/s] and data constraints ``Q`` [K] [Mbit]."""
    D = np.asarray(D, float)
    R = np.asarray(R, float)
    Q = np.asarray(Q, float)
    N, K = R.shape
    if np.any((R.max(axis=0, initial=0.0) <= 0.0) & (Q > 0.0)):
        z = np.zeros(N)
        return SpeedPlan(z, np.zeros((N, K)), np.inf, -np.inf, "infeasible")
    cap = caps(model, R)
    values = [dual_bound(model, D, R, Q, f * cap, exact=False) for f in START_FRACTIONS]
    lam0 = START_FRACTIONS[int(np.argmax(values))] * cap
    plan = _continuation(model, D, R, Q, lam0, cap, SMOOTHING)
    if not _sound(plan, R, Q):
        raise FloatingPointError("the fixed-path dual did not converge to a sound plan")
    return plan


def _sound(plan: SpeedPlan, R, Q) -> bool:
    """The plan is finite, meets every data constraint and its bounds are ordered."""
    data = np.einsum("nk,nk->k", plan.tau, R)
    return bool(
        np.all(np.isfinite(plan.T))
        and np.all(np.isfinite(plan.tau))
        and np.isfinite(plan.upper_j)
        and np.isfinite(plan.lower_j)
        and np.all(data >= Q * (1.0 - 1e-9))
        and plan.lower_j <= plan.upper_j * (1.0 + 1e-12)
    )


def _continuation(model, D, R, Q, lam, cap, levels) -> SpeedPlan:
    """Newton at each temperature of ``levels`` (the last to NEWTON_RTOL), then the primal
    plan of the last with its true cost and the dual bound."""
    scale = max(float((lam[None, :] * R).max()) - model.P_c, model.P_c)
    levels = [f * scale for f in levels]
    with np.errstate(all="ignore"):
        while True:
            mu = levels.pop(0)
            lam = _newton(model, D, R, Q, lam, cap, mu, NEWTON_RTOL if not levels else LEVEL_RTOL)
            if levels:
                continue
            T, tau = _recover(model, D, R, Q, lam, mu)
            upper = float(
                np.sum(segment_energy(D, T, model.sc, model.V_me)) + model.P_c * tau.sum()
            )
            lower = dual_bound(model, D, R, Q, lam)
            plan = SpeedPlan(T, tau, upper, lower, "optimal")
            if plan.gap <= GAP_RTOL or mu / 10.0 < MU_MIN * scale:
                return plan
            levels.append(mu / 10.0)


def _recover(model, D, R, Q, lam, mu):
    """The primal plan at lam: each segment's softmax shares of its time D / V(c_n), then
    mended to meet Q (the shares of a segment where two UEs tie are what the smoothing
    leaves least determined).  A UE k still short of Q_k takes, in this order: time of a UE
    j with data to spare, on the segments where that costs least in the Lagrangian
    (lam_j R_nj / (lam_k R_nk) smallest), until j is down to Q_j; the idle time of the
    segments where its rate is highest (P_c per second), where that is cheaper than a
    loiter; a loiter at its best segment, serving it alone.  Returns T [N] [s], tau [N x K] [s]."""
    c, s = _shares(lam, R, model.P_c, mu)
    T, _, _ = model.time(D, c)
    tau = s * T[:, None]
    data = np.einsum("nk,nk->k", tau, R)
    cap = caps(model, R)
    value = np.maximum(lam, 1e-300)[None, :] * R  # [N, K]
    for k in np.flatnonzero(data < Q):
        for j in np.flatnonzero(data > Q):
            if data[k] >= Q[k]:
                break
            seg = np.flatnonzero(tau[:, j] > 0.0)
            for n in seg[np.argsort(value[seg, j] / value[seg, k])]:
                need_s = (Q[k] - data[k]) / R[n, k]  # time k still needs here [s]
                spare_s = (data[j] - Q[j]) / R[n, j]  # time j can give here [s]
                move = min(tau[n, j], need_s, spare_s)
                tau[n, j] -= move
                tau[n, k] += move
                data[j] -= move * R[n, j]
                data[k] += move * R[n, k]
                if move == need_s or move == spare_s:
                    break
        if data[k] >= Q[k]:
            continue
        # idle time costs P_c per R_nk Mbit, a loiter cap_k per Mbit: idle time only where
        # it is the cheaper of the two
        order = np.argsort(-R[:, k])
        order = order[R[order, k] * cap[k] >= model.P_c]
        idle = np.maximum(T - tau.sum(axis=1), 0.0)[order]
        gets = np.cumsum(idle * R[order, k])
        full = int(np.searchsorted(gets, Q[k] - data[k]))  # order[:full] give all idle time
        tau[order[:full], k] += idle[:full]
        rest = Q[k] - data[k] - (gets[full - 1] if full else 0.0)
        if full < order.size:
            use = min(rest / R[order[full], k], idle[full])
            tau[order[full], k] += use
            rest -= use * R[order[full], k]
        if rest > 0.0:
            n = int(np.argmax(R[:, k]))
            T[n] += rest / R[n, k]
            tau[n, k] += rest / R[n, k]
        data = np.einsum("nk,nk->k", tau, R)
    data = np.einsum("nk,nk->k", tau, R)
    tau = tau * np.where(data < Q, np.nextafter(Q / np.maximum(data, 1e-300), np.inf), 1.0)[None, :]
    return np.maximum(T, tau.sum(axis=1)), tau


def _smoothed(model, D, R, Q, lam, mu):
    """The smoothed dual's value, gradient Q - data [K] and Hessian [K x K] at lam."""
    c, s = _shares(lam, R, model.P_c, mu)
    T, dT, phi = model.time(D, c)
    u = s * R  # d c_n / d lam_k
    value = float(lam @ Q + phi.sum())
    grad = Q - T @ u
    Tu = u * T[:, None]
    H = -((u * dT[:, None]).T @ u) - (np.diag((Tu * R).sum(axis=0)) - Tu.T @ u) / mu
    return value, grad, H


def _line_maximum(model, D, R, Q, lam, d, cap, mu):
    """The maximum of the concave smoothed dual on the segment lam + t d, t in [0, 1]
    (clipped to the box), by bisection on the sign of its slope (LINE_BISECTIONS halvings):
    the fallback where Newton's quadratic model is far off."""
    lo, hi = 0.0, 1.0
    for _ in range(LINE_BISECTIONS):
        t = 0.5 * (lo + hi)
        x = np.clip(lam + t * d, 0.0, cap)
        _, g, _ = _smoothed(model, D, R, Q, x, mu)
        if float(g @ d) > 0.0:
            lo = t
        else:
            hi = t
    return np.clip(lam + lo * d, 0.0, cap)


def _newton(model, D, R, Q, lam, cap, mu, rtol):
    """Projected Newton's method with backtracking on the concave smoothed dual over the box
    0 <= lam <= cap (Bertsekas 1982): a UE at 0 with data above Q_k, or at its cap with data
    below it, is at its optimum and stays out of the Newton system.  Stops when every other
    UE's |Q_k - data_k| <= rtol Q_k, when the line search stalls, or after NEWTON_STEPS."""
    value, grad, H = _smoothed(model, D, R, Q, lam, mu)
    for _ in range(NEWTON_STEPS):
        free = ~(((lam <= 0.0) & (grad < 0.0)) | ((lam >= cap) & (grad > 0.0)))
        if np.all(np.abs(grad[free]) <= rtol * np.maximum(Q[free], 1e-12)):
            return lam
        d = np.zeros_like(lam)
        Hf = H[np.ix_(free, free)]
        scale = np.sqrt(np.maximum(-np.diag(Hf), 1e-300))
        Hs = Hf / scale[:, None] / scale[None, :] - 1e-12 * np.eye(int(free.sum()))
        with np.errstate(all="ignore"):
            d[free] = -np.linalg.solve(Hs, grad[free] / scale) / scale  # ascent direction
        if not np.all(np.isfinite(d)) or float(grad @ d) <= 0.0:
            # no curvature to speak of (shares exponentially small): along the gradient
            # as far as the box, to the maximum on that line
            d = np.where(free, grad, 0.0)
            d *= cap / max(float(np.max(np.abs(d) / cap)), 1e-300)
            new = _line_maximum(model, D, R, Q, lam, d, cap, mu)
            v_new, g_new, H_new = _smoothed(model, D, R, Q, new, mu)
            if not (np.isfinite(v_new) and v_new > value):
                return lam
            lam, value, grad, H = new, v_new, g_new, H_new
            continue
        if 0.5 * float(grad @ d) <= DECREMENT_RTOL * abs(value):
            return lam  # Newton's predicted ascent is below what the bounds resolve
        t = 1.0
        for _ in range(BACKTRACKS):
            new = np.clip(lam + t * d, 0.0, cap)
            v_new, g_new, H_new = _smoothed(model, D, R, Q, new, mu)
            if np.isfinite(v_new) and v_new >= value + 1e-4 * float(grad @ (new - lam)):
                break
            t *= 0.5
        else:  # the quadratic model is far off (a flat region of the softmax): bisect
            new = _line_maximum(model, D, R, Q, lam, d, cap, mu)
            v_new, g_new, H_new = _smoothed(model, D, R, Q, new, mu)
            if not (np.isfinite(v_new) and v_new > value):
                return lam  # no ascent left at this precision
        lam, value, grad, H = new, v_new, g_new, H_new
    return lam
