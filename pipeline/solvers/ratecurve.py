"""Fig. 2 study (kind = "rate"): closed-form rate R-hat vs Monte Carlo along a line (SISU).

:func:`rate_curve` is pure (study in, dict out).  The dict has the fields of the
``/rate/curve`` channel of docs/design.md section 3; the runner stores it as the study's one MCAP
archive ``<out>/<study>/rate_curve_<case id>.mcap``.
"""

from __future__ import annotations

import time

import numpy as np


def rate_curve(study) -> dict:
    """Rate of UE 1 [Mbit/s] with the UAV at (x, 0), x on ``study.rate`` [m].

    Closed form: eqs. (55)-(56), the MIMU form of eq. (19) (all IRSs of the scenario serve UE 1,
    ``rate_general``), at the paper's fixed-angle LoS probabilities, with both E[C^2] options
    (docs/design.md section 2).  Monte Carlo (``model.montecarlo``): the same fixed-angle
    probabilities (what the closed form assumes), and, as an extra, the per-position
    geometric probabilities of eq. (6).  Returns lists of floats, keyed as
    ``/rate/curve`` (docs/design.md section 3) plus ``monte_carlo_geometric_los_*``, ``p_U``,
    ``p_I`` and timing.
    """
    from pipeline.model.channel import distances, link_gains, los_probability
    from pipeline.model.montecarlo import geometric_los, monte_carlo_rates
    from pipeline.model.rate import rate_general

    sc, rc = study.scenario, study.rate
    q = rc.positions()
    x = q[:, 0]
    q_U = np.asarray(sc.q_U, float)[:1]
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    d_U = distances(q, q_U, sc.H_A, sc.H_U)
    d_I = distances(q, q_I, sc.H_A, sc.H_I)

    closed = rate_general(link_gains(sc, E_C2="paper"), d_U, d_I)[:, 0]
    closed_exact = rate_general(link_gains(sc, E_C2="exact"), d_U, d_I)[:, 0]

    p_U = float(los_probability(sc.theta_U, sc.a_U, sc.b_U))
    p_I = float(los_probability(sc.theta_I, sc.a_I, sc.b_I))
    # in (0, 1] along the curve: the study checks refuse a scenario that gives others
    # (pipeline.study.physics.rate_curve_problem)
    with np.errstate(over="ignore"):
        pg_U, pg_I = geometric_los(sc, q)
    t0 = time.perf_counter()
    mc = monte_carlo_rates(
        sc, q, {"fixed": (p_U, p_I), "geometric": (pg_U, pg_I)}, k=0, draws=rc.draws, seed=rc.seed
    )
    mc_s = time.perf_counter() - t0

    def mbps(v):
        return [float(z) / 1e6 for z in v]

    return {
        "uav_x_m": [float(z) for z in x],
        "closed_form_mbps": mbps(closed),
        "closed_form_exact_moment_mbps": mbps(closed_exact),
        "monte_carlo_mbps": mbps(mc["fixed"].mean_bps),
        "monte_carlo_stderr_mbps": mbps(mc["fixed"].stderr_bps),
        "monte_carlo_geometric_los_mbps": mbps(mc["geometric"].mean_bps),
        "monte_carlo_geometric_los_stderr_mbps": mbps(mc["geometric"].stderr_bps),
        "p_U": p_U,
        "p_I": p_I,
        "draws": int(rc.draws),
        "seed": int(rc.seed),
        "monte_carlo_time_s": mc_s,
    }
