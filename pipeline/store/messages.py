"""JSON codecs and JSON schemas of the archive messages (docs/design.md section 3).

Floats: JSON numbers use Python's shortest round-trip ``repr``, so every finite float64 reads
back bit-identical (including ``-0.0``).  JSON has no NaN/inf: they are written as the strings
``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` (the schemas allow ``number | string``) and decoded
back to floats.  Arrays are nested lists of float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.study.jsonvalues import enc_array, enc_float, map_nested, plain
from pipeline.study.stage import Iterate, Result

TOPIC_ITERATE = "/sca/iterate"
TOPIC_RESULT = "/run/result"
TOPIC_RATE = "/rate/curve"
TOPIC_VERIFY = "/verify/delivered"

# ------------------------------------------------------------------------- JSON encoding

_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def dec_float(x) -> float:
    if isinstance(x, str):
        if x not in _NONFINITE:
            raise ValueError(f"bad float token {x!r}")
        return _NONFINITE[x]
    if x is None:
        raise ValueError("null where a number was expected")
    return float(x)


def dec_array(x) -> np.ndarray | None:
    if x is None:
        return None
    try:
        return np.asarray(x, dtype=np.float64)
    except (ValueError, TypeError):
        return np.asarray(map_nested(x, dec_float), dtype=np.float64)


def dec_required_array(x) -> np.ndarray:
    """:func:`dec_array` of a field its schema does not let be null: a null there is a message
    that does not match its schema (ValueError, as :func:`dec_float` raises for a number)."""
    a = dec_array(x)
    if a is None:
        raise ValueError("null where an array was expected")
    return a


# ------------------------------------------------------------------------------- schemas

_NUM: dict[str, Any] = {
    "type": ["number", "string"],
    "description": "float64; 'NaN'/'Infinity'/'-Infinity' for non-finite",
}


def _arr(desc: str, nullable: bool = False) -> dict[str, Any]:
    s: dict[str, Any] = {
        "type": ["array", "null"] if nullable else "array",
        "items": {},
        "description": desc,
    }
    return s


ITERATE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.sca_iterate",
    "description": "One SCA iteration; iteration 0 is the initial point (docs/design.md section 3)",
    "type": "object",
    "properties": {
        "iteration": {"type": "integer", "minimum": 0},
        "q_m": _arr("trajectory [(N+1) x 2] [m]"),
        "T_s": _arr("segment durations [N] [s]"),
        "tau_s": _arr("transmission time per segment and UE [N x K] [s]"),
        "eta_s": _arr("IRS-assisted time [N x W x K] [s] (matching only)", nullable=True),
        "A": _arr("rate slack [sqrt(Mbit)]", nullable=True),
        "objective_j": dict(_NUM, description="convex subproblem value [J] (NaN at iteration 0)"),
        "energy_j": dict(_NUM, description="E_tot of (q, T, tau) recomputed with P(V) [J]"),
        "solver_status": {"type": "string"},
        "solve_time_s": dict(_NUM, description="subproblem solve time [s] (ignored by diff)"),
        "build_time_s": dict(_NUM, description="subproblem build time [s] (ignored by diff)"),
        "N": {"type": "integer", "minimum": 0, "description": "path segments [-]"},
        "refinement": {
            "type": "integer",
            "minimum": 0,
            "description": "path refinements before this iterate [-] (absent: 0)",
        },
        "coarsening": {
            "type": "integer",
            "minimum": 1,
            "description": "segments of the problem's discretization merged into "
            "one in this iterate: > 1 in the coarse phase of "
            "solver.coarse_to_fine, whose iterates are not plans "
            "of the problem: a coarse segment merging s_n of its "
            "segments meets s_n Delta_max [-] (absent: 1)",
        },
        "ipm_iterations": {
            "type": "integer",
            "minimum": 0,
            "description": "interior-point iterations of the subproblem solve, "
            "recovery solves included [-] (absent: 0)",
        },
        "recovery": {
            "type": "string",
            "description": "how a subproblem the conic solver did not solve at once "
            "was recovered, e.g. 'fresh solver' (absent or '': none)",
        },
        "g": _arr(
            "transmit-point weights g_k of eq. (76) [K] [-] (low_complexity_speed; "
            "absent or null: none)",
            nullable=True,
        ),
    },
    "required": [
        "iteration",
        "q_m",
        "T_s",
        "tau_s",
        "eta_s",
        "A",
        "objective_j",
        "energy_j",
        "solver_status",
        "solve_time_s",
        "build_time_s",
    ],
}

RESULT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.run_result",
    "description": (
        "Final outcome of a case, judged on the original problem (docs/design.md section 3)"
    ),
    "type": "object",
    "properties": {
        "technique": {"type": "string"},
        "Q_mbit": _arr("data constraint per UE [K] [Mbit]"),
        "energy_j": dict(_NUM, description="E_tot [J]"),
        "q_m": _arr("trajectory [(N+1) x 2] [m]"),
        "T_s": _arr("segment durations [N] [s]"),
        "tau_s": _arr("[N x K] [s]"),
        "eta_s": _arr("[N x W x K] [s]", nullable=True),
        "data_mbit": _arr("delivered data per UE [K] [Mbit] (closed-form rate at q[n])"),
        "feasible": {"type": "boolean"},
        "converged": {"type": "boolean"},
        "iterations": {"type": "integer", "minimum": 0},
        "status": {"type": "string"},
        "wall_time_s": dict(_NUM, description="[s] (ignored by diff)"),
        "residuals": {
            "type": "object",
            "additionalProperties": _NUM,
            "description": "worst violation per constraint of the original problem",
        },
        "refinements": {
            "type": "integer",
            "minimum": 0,
            "description": "path refinements [-] (absent: 0)",
        },
        "discretization_converged": {
            "type": ["boolean", "null"],
            "description": "the 'converged' discretization's verdict; null (or absent): not judged",
        },
    },
    "required": [
        "technique",
        "Q_mbit",
        "energy_j",
        "q_m",
        "T_s",
        "tau_s",
        "eta_s",
        "data_mbit",
        "feasible",
        "converged",
        "iterations",
        "status",
        "wall_time_s",
    ],
}

RATE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.rate_curve",
    "description": "Fig. 2: SISU expected rate along y = 0 (docs/design.md sections 2-3)",
    "type": "object",
    "properties": {
        "uav_x_m": _arr("UAV x position [m]"),
        "closed_form_mbps": _arr("closed-form expected rate, the paper's E[C^2] [Mbit/s]"),
        "closed_form_exact_moment_mbps": _arr("closed form with the exact E[C^2] [Mbit/s]"),
        "monte_carlo_mbps": _arr("Monte Carlo mean rate [Mbit/s]"),
        "monte_carlo_stderr_mbps": _arr("standard error of the Monte Carlo mean [Mbit/s]"),
    },
    "required": [
        "uav_x_m",
        "closed_form_mbps",
        "closed_form_exact_moment_mbps",
        "monte_carlo_mbps",
        "monte_carlo_stderr_mbps",
    ],
}

VERIFY_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.verify_delivered",
    "description": "Data a plan delivers under instantaneous channels, over simulated flights "
    "(pipeline/model/delivery.py; docs/design.md section 3)",
    "type": "object",
    "properties": {
        "technique": {"type": "string"},
        "Q_mbit": _arr("data constraint per UE [K] [Mbit]"),
        "chi_mbit": {
            "type": ["number", "string", "array"],
            "items": {},
            "description": "the plan's data margin chi [Mbit]: one number (every UE alike) or "
            "one per UE [K]",
        },
        "energy_j": dict(_NUM, description="E_tot of the plan [J]"),
        "planned_mbit": _arr("closed-form data of the plan, sum tau R-hat, per UE [K] [Mbit]"),
        "delivered_mbit": _arr("data delivered in each flight [F x K] [Mbit]"),
        "mean_mbit": _arr("mean delivered [K] [Mbit]"),
        "mean_se_mbit": _arr("its Monte Carlo standard error [K] [Mbit]"),
        "p5_mbit": _arr("5th percentile of the delivered data [K] [Mbit]"),
        "p5_se_mbit": _arr("its standard error (order statistics) [K] [Mbit]"),
        "p_met": _arr("P(delivered >= Q) [K] [-]"),
        "p_met_se": _arr("its binomial standard error [K] [-]"),
        "p_all_met": dict(_NUM, description="P(every UE gets Q in the same flight) [-]"),
        "settings": {
            "type": "object",
            "description": "flights, los, blockage, blockage_cell_m, seed",
        },
        "wall_time_s": dict(_NUM, description="[s] (ignored by diff)"),
    },
    "required": [
        "technique",
        "Q_mbit",
        "chi_mbit",
        "energy_j",
        "planned_mbit",
        "delivered_mbit",
        "mean_mbit",
        "mean_se_mbit",
        "p5_mbit",
        "p5_se_mbit",
        "p_met",
        "p_met_se",
        "p_all_met",
        "settings",
        "wall_time_s",
    ],
}

SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_ITERATE: ITERATE_SCHEMA,
    TOPIC_RESULT: RESULT_SCHEMA,
    TOPIC_RATE: RATE_SCHEMA,
    TOPIC_VERIFY: VERIFY_SCHEMA,
}

RATE_FIELDS = tuple(RATE_SCHEMA["required"])


def iterate_message(it: Iterate) -> dict:
    return {
        "iteration": int(it.iteration),
        "q_m": enc_array(it.q_m),
        "T_s": enc_array(it.T_s),
        "tau_s": enc_array(it.tau_s),
        "eta_s": enc_array(it.eta_s),
        "A": enc_array(it.A),
        "objective_j": enc_float(it.objective_j),
        "energy_j": enc_float(it.energy_j),
        "solver_status": str(it.solver_status),
        "solve_time_s": enc_float(it.solve_time_s),
        "build_time_s": enc_float(it.build_time_s),
        "N": it.N,
        "refinement": int(it.refinement),
        "coarsening": int(it.coarsening),
        "ipm_iterations": int(it.ipm_iterations),
        "recovery": str(it.recovery),
        "g": enc_array(it.g),
    }


def result_message(res: Result) -> dict:
    return {
        "technique": str(res.technique),
        "Q_mbit": enc_array(res.Q_mbit),
        "energy_j": enc_float(res.energy_j),
        "q_m": enc_array(res.q_m),
        "T_s": enc_array(res.T_s),
        "tau_s": enc_array(res.tau_s),
        "eta_s": enc_array(res.eta_s),
        "data_mbit": enc_array(res.data_mbit),
        "feasible": bool(res.feasible),
        "converged": bool(res.converged),
        "iterations": int(res.iterations),
        "status": str(res.status),
        "wall_time_s": enc_float(res.wall_time_s),
        "residuals": {str(k): enc_float(v) for k, v in (res.residuals or {}).items()},
        "refinements": int(res.refinements),
        "discretization_converged": (
            None if res.discretization_converged is None else bool(res.discretization_converged)
        ),
    }


def verification_message(
    d, technique: str, chi_mbit, energy_j: float, settings: dict, wall_time_s: float
) -> dict:
    """The ``/verify/delivered`` message of a :class:`pipeline.model.delivery.Delivery` ``d``."""
    return {
        "technique": str(technique),
        "Q_mbit": enc_array(d.Q_mbit),
        "chi_mbit": (
            enc_array(np.asarray(chi_mbit, float))
            if isinstance(chi_mbit, (tuple, list))
            else enc_float(chi_mbit)
        ),
        "energy_j": enc_float(energy_j),
        "planned_mbit": enc_array(d.planned_mbit),
        "delivered_mbit": enc_array(d.delivered_mbit),
        "mean_mbit": enc_array(d.mean_mbit),
        "mean_se_mbit": enc_array(d.mean_se_mbit),
        "p5_mbit": enc_array(d.p5_mbit),
        "p5_se_mbit": enc_array(d.p5_se_mbit),
        "p_met": enc_array(d.p_met),
        "p_met_se": enc_array(d.p_met_se),
        "p_all_met": enc_float(d.p_all_met),
        "settings": plain(settings),
        "wall_time_s": enc_float(wall_time_s),
    }


def verification_from_message(m: dict) -> dict:
    """A ``/verify/delivered`` message decoded: arrays as numpy, numbers as floats."""
    out: dict[str, Any] = {}
    for key in VERIFY_SCHEMA["required"]:
        v = m[key]
        if key in ("technique",):
            out[key] = str(v)
        elif key == "settings":
            out[key] = dict(v)
        elif key == "chi_mbit":  # one number, or one per UE
            out[key] = (
                tuple(dec_required_array(v).tolist()) if isinstance(v, list) else dec_float(v)
            )
        elif VERIFY_SCHEMA["properties"][key].get("type") == "array":
            out[key] = dec_array(v)
        else:
            out[key] = dec_float(v)
    return out


def iterate_from_message(m: dict) -> Iterate:
    return Iterate(
        iteration=int(m["iteration"]),
        q_m=dec_required_array(m["q_m"]),
        T_s=dec_required_array(m["T_s"]),
        tau_s=dec_required_array(m["tau_s"]),
        eta_s=dec_array(m["eta_s"]),
        A=dec_array(m["A"]),
        objective_j=dec_float(m["objective_j"]),
        energy_j=dec_float(m["energy_j"]),
        solver_status=str(m["solver_status"]),
        solve_time_s=dec_float(m["solve_time_s"]),
        build_time_s=dec_float(m["build_time_s"]),
        refinement=int(m.get("refinement", 0)),
        coarsening=int(m.get("coarsening", 1)),
        ipm_iterations=int(m.get("ipm_iterations", 0)),
        recovery=str(m.get("recovery", "")),
        g=dec_array(m.get("g")),
    )


def result_from_message(m: dict) -> Result:
    return Result(
        technique=str(m["technique"]),
        Q_mbit=dec_required_array(m["Q_mbit"]),
        energy_j=dec_float(m["energy_j"]),
        q_m=dec_required_array(m["q_m"]),
        T_s=dec_required_array(m["T_s"]),
        tau_s=dec_required_array(m["tau_s"]),
        eta_s=dec_array(m["eta_s"]),
        data_mbit=dec_required_array(m["data_mbit"]),
        feasible=bool(m["feasible"]),
        converged=bool(m["converged"]),
        iterations=int(m["iterations"]),
        status=str(m["status"]),
        wall_time_s=dec_float(m["wall_time_s"]),
        residuals={k: dec_float(v) for k, v in m.get("residuals", {}).items()},
        refinements=int(m.get("refinements", 0)),
        discretization_converged=(
            None
            if m.get("discretization_converged") is None
            else bool(m["discretization_converged"])
        ),
    )
