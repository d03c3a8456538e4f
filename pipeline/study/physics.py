"""Load-time physics of a scenario: every quantity the model derives from it is finite and
positive, so that a study that passes validation cannot give NaN or infinite energies mid-run.

Checked in this order, each naming the study keys that cause a failure:

1. no IRS-UE distance d_wk is zero (the IRS-UE path loss d_wk^-alpha of eq. (23) would be
   infinite);
2. the noise power B sigma^2 [W];
3. the link gains of eqs. (21)-(24) (``model.channel.link_gains``, both E[C^2] options);
4. the rotary-wing power model: P(0), P(V_max) [W], delta_b, delta_p of (P2) and V_e [m/s];
5. the closed-form rates (no IRS and IRS matching, with their distance gradients) at q_0, q_F
   and above every UE and IRS: finite, and each UE's own direct-link rate above it at least
   :data:`MIN_RATE_BPS`.

Everything is evaluated with numpy floating-point errors raised (underflow excepted), so an
overflow inside the model is caught even where its result would look finite.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.channel import distances, link_gains, noise_power_w
from pipeline.model.power import delta_b, delta_p, flight_power, max_range_speed
from pipeline.model.rate import segment_rates

#: the smallest direct-link rate of a UE with the UAV right above it that is a UAV problem at
#: all [bit/s]: Q = 1 Mbit would take 11 days of hovering; the paper's scenario gives ~2e7
#: (sigma2_dBm_Hz = 200 gives 1e-24 and E_tot = 8.6e33 J from Algorithm 2 before this check)
MIN_RATE_BPS = 1.0

_POWER_KEYS = ("V_max", "P_0", "P_i", "U_tip", "v_0", "d_0", "rho", "s", "A_p")
_GAIN_KEYS = (
    "P_c",
    "beta_0",
    "B",
    "sigma2_dBm_Hz",
    "alpha",
    "M",
    "kappa_U",
    "kappa_I",
    "kappa",
    "H_I",
    "H_U",
    "q_I",
    "q_U",
)
_RATE_KEYS = ("H_A", "H_U", "H_I", "alpha_U", "alpha_I") + _GAIN_KEYS + ("q_0", "q_F")


def _bad(x) -> bool:
    """True unless every entry of ``x`` is finite and > 0."""
    a = np.asarray(x, float)
    return not bool(np.all(np.isfinite(a)) and np.all(a > 0))


def _irs_ue_distance(sc) -> str | None:
    if not len(sc.q_I):
        return None
    d = distances(np.asarray(sc.q_I, float), np.asarray(sc.q_U, float), sc.H_I, sc.H_U)
    if np.all(d > 0):
        return None
    w, k = (int(i) for i in np.argwhere(~(d > 0))[0])
    return (
        f"IRS {w} at {tuple(sc.q_I[w])} and UE {k} at {tuple(sc.q_U[k])} are at the same "
        f"point (H_I = H_U = {sc.H_U} m): the IRS-UE distance is 0 and its path loss "
        f"d^-alpha infinite"
    )


def _noise(sc) -> str | None:
    n = noise_power_w(sc)
    return None if not _bad(n) else f"the noise power B sigma^2 = {n!r} W is not finite and > 0"


def _gains(sc) -> str | None:
    for option in ("paper", "exact"):
        g = link_gains(sc, option)
        for _name, what, v in (
            ("eps_U", "gamma_U^2 = beta_0 P_c / (B sigma^2)", g.eps_U),
            ("zeta_U", "gamma'_U", g.zeta_U),
            ("eps_I", f"gamma_I^2 (E_C2 = {option!r})", g.eps_I),
            ("zeta_I", "gamma'_I", g.zeta_I),
        ):
            if np.size(v) and _bad(v):
                worst = np.asarray(v, float).ravel()
                bad = float(worst[~(np.isfinite(worst) & (worst > 0))][0])
                return f"the link gain {what} = {bad!r} is not finite and > 0"
    return None


def _power(sc) -> str | None:
    for what, f in (
        ("P(0)", lambda: flight_power(0.0, sc)),
        ("P(V_max)", lambda: flight_power(sc.V_max, sc)),
        ("delta_b = 3 / U_tip^2", lambda: delta_b(sc)),
        ("delta_p = d_0 rho s A_p / 2", lambda: delta_p(sc)),
    ):
        v = float(f())
        if _bad(v):
            return f"the flight power model gives {what} = {v!r}, not finite and > 0"
    if sc.V_max < 0.5:
        return (
            f"V_e = argmin P(V)/V is searched in [0.5, V_max] m/s, empty for V_max = {sc.V_max} m/s"
        )
    v_e = max_range_speed(sc)
    if _bad(v_e):
        return f"the maximum-range speed V_e = {v_e!r} m/s is not finite and > 0"
    return None


def _rates(sc) -> str | None:
    g = link_gains(sc)
    pts = [sc.q_0, sc.q_F, *sc.q_U, *sc.q_I]
    q = np.asarray(pts + [sc.q_F], float)  # segment_rates uses q[:-1]
    for technique, gains in (("no_irs", g.without_irs()), ("matching", g)):
        if technique == "matching" and not len(sc.q_I):
            continue
        R, *grads = segment_rates(gains, sc, q, technique, grad=True)
        for name, v in [("rate", R)] + [("rate gradient", gr) for gr in grads]:
            if not np.all(np.isfinite(v)):
                return f"the {technique} {name} is not finite at some UAV position"
    K = len(sc.q_U)
    R_direct = segment_rates(g.without_irs(), sc, q, "no_irs")  # [P, K] [bit/s]
    own = R_direct[2 + np.arange(K), np.arange(K)]
    if _bad(own):
        k = int(np.argmax(~(np.isfinite(own) & (own > 0))))
        return (
            f"the direct-link rate of UE {k} with the UAV right above it is {float(own[k])!r} "
            f"bit/s (H_A - H_U = {sc.H_A - sc.H_U} m), not > 0"
        )
    if np.min(own) < MIN_RATE_BPS:
        k = int(np.argmin(own))
        return (
            f"the direct-link rate of UE {k} with the UAV right above it is "
            f"{float(own[k]):.3g} bit/s, below {MIN_RATE_BPS:g} bit/s: no flight could "
            f"deliver its data (the paper's scenario gives about 2e7 bit/s)"
        )
    return None


#: (check, what it evaluates, the scenario keys it depends on: most likely culprits first)
CHECKS = (
    (_irs_ue_distance, "the IRS-UE distances", ("H_I", "H_U", "q_I", "q_U")),
    (_noise, "the noise power", ("B", "sigma2_dBm_Hz")),
    (_gains, "the link gains", _GAIN_KEYS),
    (_power, "the flight power", _POWER_KEYS),
    (_rates, "the rates", _RATE_KEYS),
)


def _run(check, what: str, sc) -> str | None:
    """The problem found by ``check`` (numpy overflow, division by zero and invalid values
    raised), or None."""
    try:
        with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
            return check(sc)
    except FloatingPointError as e:
        return f"evaluating {what} fails: {e}"
    except (OverflowError, ZeroDivisionError) as e:
        return f"evaluating {what} fails: {e.args[-1]}"


def _fails(check, what: str):
    """``fails(scenario, solver)`` for ``cause``: whether ``check`` finds a problem."""
    return lambda s, o: _run(check, what, s) is not None


def physics_problem(sc, cause) -> str | None:
    """The first problem of scenario ``sc`` as ``"<keys>: <what>"``, or None if it is sound.

    ``cause(fails, keys)`` names the keys among ``keys`` that make ``fails(scenario, solver)``
    true (:func:`pipeline.study.values.cause_finder`)."""
    for check, what, keys in CHECKS:
        problem = _run(check, what, sc)
        if problem is not None:
            blame = cause(_fails(check, what), tuple(f"scenario.{k}" for k in keys))
            return f"{blame}: {problem}"
    return None


def rate_curve_problem(scenario, rate) -> str | None:
    """Why the Fig. 2 curve of a rate study cannot be computed, or None: the scenario's
    a_U/b_U/a_I/b_I must give geometric LoS probabilities (eq. (6)) in (0, 1] at every UAV
    position of the curve (``rate``: :class:`pipeline.study.schema.RateCurve`)."""
    from pipeline.model.montecarlo import geometric_los

    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        pg_U, pg_I = geometric_los(scenario, rate.positions())
    if np.all((pg_U > 0) & (pg_U <= 1)) and np.all((pg_I > 0) & (pg_I <= 1)):
        return None
    return (
        "scenario.a_U/b_U/a_I/b_I give geometric LoS probabilities outside (0, 1] along "
        "the curve; expected (0, 1]"
    )
