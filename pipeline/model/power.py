"""Rotary-wing UAV power model of Sec. II-B (Table I) and the energy of a discretized path."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar


def flight_power(V, sc):
    """P(V) [W] at speed ``V`` [m/s], eq. (11) (Sec. II-B, Zeng, Xu & Zhang 2019,
    Table I values in ``sc``).

    P(V) = P_0 (1 + 3V^2/U_tip^2) + P_i (sqrt(1 + V^4/(4 v_0^4)) - V^2/(2 v_0^2))^{1/2}
           + (1/2) d_0 rho s A_p V^3.
    """
    V = np.asarray(V, dtype=float)
    blade = sc.P_0 * (1.0 + 3.0 * V**2 / sc.U_tip**2)
    x = V**2 / (2.0 * sc.v_0**2)
    # sqrt(1 + x^2) - x written as 1 / (sqrt(1 + x^2) + x): no cancellation at high speed
    induced = sc.P_i * np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))
    parasite = 0.5 * sc.d_0 * sc.rho * sc.s * sc.A_p * V**3
    return blade + induced + parasite


def flight_power_slope(V, sc):
    """dP/dV [W s/m] of eq. (11) at speed ``V`` [m/s] (analytic; Table I values in ``sc``).

    With x = V^2/(2 v_0^2) and z = sqrt(1 + x^2) - x: d/dV of P_i z^{1/2} is
    -P_i z^{1/2} V / (2 v_0^2 sqrt(1 + x^2)).
    """
    V = np.asarray(V, dtype=float)
    x = V**2 / (2.0 * sc.v_0**2)
    z = 1.0 / (np.sqrt(1.0 + x * x) + x)
    blade = 6.0 * sc.P_0 * V / sc.U_tip**2
    induced = -sc.P_i * np.sqrt(z) * V / (2.0 * sc.v_0**2 * np.sqrt(1.0 + x * x))
    parasite = 1.5 * sc.d_0 * sc.rho * sc.s * sc.A_p * V**2
    return blade + induced + parasite


def segment_energy(D, T, sc, V_me: float | None = None):
    """h-tilde(T) [J]: the least energy of covering a segment of length ``D`` [m] in time
    ``T`` [s] when the UAV may fly more than D: T P(max(D/T, V_me)), a convex function of
    T never above the segment term T P(D/T) of eq. (12) (not its convex envelope: that one
    lies above it where D/T < V_me; this one lets the UAV fly further).

    D/T >= V_me (:func:`max_endurance_speed`): flown at the one speed D/T.  D/T < V_me:
    flying at V_me, the least power min_V P(V), for the whole time T and so a distance
    V_me T >= D (the extra distance back and forth at the segment's start: eq. (11) has no
    turning cost, and it beats hovering, P(V_me) < P(0)).  Convex in T for each D >= 0,
    because P is convex above V_me.  ``D``, ``T`` broadcast; T > 0 where D > 0.
    """
    V_me = max_endurance_speed(sc) if V_me is None else V_me
    D = np.asarray(D, dtype=float)
    T = np.asarray(T, dtype=float)
    V = np.divide(D, T, out=np.zeros(np.broadcast(D, T).shape), where=T > 0)
    return T * flight_power(np.maximum(V, V_me), sc)


def delta_b(sc) -> float:
    """delta_b = 3 / U_tip^2 [s^2/m^2] of (P2)."""
    return 3.0 / sc.U_tip**2


def delta_p(sc) -> float:
    """delta_p = (1/2) d_0 rho s A_p [kg/m] of (P2)."""
    return 0.5 * sc.d_0 * sc.rho * sc.s * sc.A_p


def max_range_speed(sc) -> float:
    """V_e = argmin_V P(V)/V [m/s], the minimum energy per metre (Sec. IV-C)."""
    r = minimize_scalar(
        lambda v: float(flight_power(v, sc)) / v,
        bounds=(0.5, sc.V_max),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return float(r.x)


def max_endurance_speed(sc) -> float:
    """V_me = argmin_V P(V) [m/s], the minimum power speed."""
    r = minimize_scalar(
        lambda v: float(flight_power(v, sc)),
        bounds=(0.0, sc.V_max),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return float(r.x)


def segment_lengths(q) -> np.ndarray:
    """Delta_n = ||q[n+1] - q[n]|| [m] for a path q [(N+1) x 2]."""
    return np.linalg.norm(np.diff(np.asarray(q, float), axis=0), axis=1)


def speeds(q, T, idle: float = 0.0) -> np.ndarray:
    """V_n = Delta_n / T_n [m/s] for a path q [(N+1) x 2] [m] and durations T [N] [s];
    ``idle`` where T_n = 0: 0 for the energy (a segment with no time has no length either),
    NaN for a plotted speed profile (a gap, not a stop)."""
    D = segment_lengths(q)
    T = np.asarray(T, float)
    return np.divide(D, T, out=np.full_like(D, idle), where=T > 0)


def trajectory_energy(q, T, tau, sc) -> float:
    """E_tot = sum_n T_n P(Delta_n / T_n) + P_c sum_{n,k} tau_nk [J] (eq. (12) on the
    discretized path; the objective of (P1)/(P4)).

    ``q`` [(N+1) x 2] [m], ``T`` [N] [s], ``tau`` [N x K] (or [N]) [s].  A segment with
    T_n = 0 must have Delta_n = 0 and contributes nothing.
    """
    T = np.asarray(T, float)
    return float(np.sum(T * flight_power(speeds(q, T), sc)) + sc.P_c * np.sum(tau))


def reference_values(sc) -> dict:
    """The values the figures and claims compare against, of scenario ``sc``: V_e = argmin
    P(V)/V and V_me = argmin P(V) [m/s], and the hovering power P(0) [W].  The runner stores
    them in each archive's provenance, so an archive reports the values of the model that made
    it."""
    return {
        "V_e_mps": max_range_speed(sc),
        "V_me_mps": max_endurance_speed(sc),
        "P_hover_w": float(flight_power(0.0, sc)),
    }
