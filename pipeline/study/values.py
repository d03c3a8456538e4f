"""Value checks and coercion of a study's tables: numbers, points, no-fly zones and choices
(:func:`coerce_table`), the checks of a whole scenario (:func:`validate_scenario`), and the
cause finder that names the keys behind a failed load-time check (:func:`cause_finder`)."""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import fields
from typing import Any

from pipeline.model.nofly import no_fly_safe_radius
from pipeline.study.schema import ConfigError, Scenario, SolverOptions, Study, show_value

# ----------------------------------------------------------------------------- validation

# a_U, b_U, a_I, b_I are not range-checked on their own: what must hold is that the LoS
# probability they give is in (0, 1] (validate_scenario), which is the physical requirement.
POSITIVE = {
    "H_A",
    "M",
    "beta_0",
    "alpha_I",
    "alpha_U",
    "alpha",
    "B",
    "P_c",
    "Delta_max",
    "V_max",
    "P_0",
    "P_i",
    "U_tip",
    "v_0",
    "d_0",
    "rho",
    "s",
    "A_p",
    "epsilon",
    "max_iterations",
    "N_hover",
    "points",
    "draws",
    "N_max",
    "coarse_to_fine",
    "max_steps",
}


NONNEG = {
    "H_I",
    "H_U",
    "kappa_I",
    "kappa_U",
    "kappa",
    "chi_mbit",
    "N_headroom",
    "tsp_heuristic_above",
    "seed",
    "check_seed",
}


CHOICES = {
    "E_C2": ("paper", "exact"),
    "g_rule": ("min_f",),
    "moving_share": ("best_rate", "equal"),
    "kind": ("sca", "rate", "map", "deployments"),
    "placement": ("near_ue", "uniform"),
    "backend": ("direct", "cvxpy"),
    "initial": ("paper", "low_complexity", "low_complexity_speed"),
    "acceleration": ("extrapolation", "none"),
    "discretization": ("paper", "converged"),
}


def bad_value(src: str, key: str, given: Any, allowed: str) -> ConfigError:
    return ConfigError(f"{src}: {key} = {show_value(given)} is not allowed; expected {allowed}")


def as_float(src, key, v, given=None) -> float:
    """float(v), or a ConfigError for an integer beyond the float range (about 1.8e308)."""
    try:
        return float(v)
    except OverflowError:
        raise bad_value(
            src,
            key,
            v if given is None else given,
            "a number within the float range (magnitude below 1.8e308)",
        ) from None


def check_number(src, key, v, want_int: bool):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad_value(src, key, v, "an integer" if want_int else "a number")
    as_float(src, key, v)
    if want_int and not isinstance(v, int):
        if float(v).is_integer():
            v = int(v)
        else:
            raise bad_value(src, key, v, "an integer")
    if not math.isfinite(v):
        raise bad_value(src, key, v, "a finite number")
    name = key.rsplit(".", 1)[-1].split("[", 1)[0]  # "scenario.M" -> "M"
    if name in POSITIVE and not v > 0:
        raise bad_value(src, key, v, "a value > 0")
    if name in NONNEG and not v >= 0:
        raise bad_value(src, key, v, "a value >= 0")
    return v


def check_point(src, key, v):
    if (
        not isinstance(v, (list, tuple))
        or len(v) != 2
        or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in v)
    ):
        raise bad_value(src, key, v, "a 2-D point [x, y] in metres")
    if not all(math.isfinite(as_float(src, key, c, given=v)) for c in v):
        raise bad_value(src, key, v, "a 2-D point with finite coordinates")
    return (float(v[0]) + 0.0, float(v[1]) + 0.0)  # + 0.0: -0.0 is 0.0 (one case id)


def check_points(src, key, v, allow_empty: bool):
    if not isinstance(v, (list, tuple)):
        raise bad_value(src, key, v, "a list of 2-D points [[x, y], ...] in metres")
    if not v and not allow_empty:
        raise bad_value(src, key, v, "a non-empty list of 2-D points [[x, y], ...]")
    return tuple(check_point(src, f"{key}[{i}]", p) for i, p in enumerate(v))


def check_zones(src, key, v):
    """solver.no_fly: a list of circles [[x, y, r], ...] [m], r > 0."""
    from pipeline.study.limits import (
        LENGTH_MAX_M,
        NO_FLY_MAX,
    )  # local: the study checks stay import-light

    if not isinstance(v, (list, tuple)):
        raise bad_value(src, key, v, "a list of circles [[x, y, radius], ...] in metres")
    if len(v) > NO_FLY_MAX:
        raise bad_value(src, key, v, f"at most {NO_FLY_MAX} zones (pipeline/study/limits.py)")
    zones = []
    for i, z in enumerate(v):
        if (
            not isinstance(z, (list, tuple))
            or len(z) != 3
            or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in z)
            or not all(math.isfinite(as_float(src, f"{key}[{i}]", c, given=z)) for c in z)
            or not z[2] > 0
            or not all(abs(c) <= LENGTH_MAX_M for c in z)
        ):  # else the margins overflow
            raise bad_value(
                src,
                f"{key}[{i}]",
                z,
                f"a circle [x, y, radius] in metres, finite, "
                f"radius > 0, each within {LENGTH_MAX_M:g} m (README, Limits)",
            )
        zones.append(tuple(float(c) + 0.0 for c in z))
    return tuple(zones)


def check_chi(src, key, v):
    """solver.chi_mbit: one margin >= 0 [Mbit] for every UE (a float), or a list of them, one
    per UE (a tuple of floats; its length is checked against K with the scenario,
    :func:`check_chi_count`)."""
    if isinstance(v, (list, tuple)):
        if not v:
            raise bad_value(src, key, v, "a margin >= 0 [Mbit], or a list of one per UE")
        return tuple(
            float(check_number(src, f"{key}[{i}]", c, False)) + 0.0 for i, c in enumerate(v)
        )
    return float(check_number(src, key, v, False)) + 0.0  # + 0.0: -0.0 is 0.0 (one id)


def check_chi_count(src: str, chi, K: int, where: str = "") -> None:
    """A per-UE solver.chi_mbit has one margin per UE: ConfigError naming both counts."""
    if isinstance(chi, tuple) and len(chi) != K:
        raise bad_value(
            src,
            "solver.chi_mbit",
            list(chi),
            f"one margin [Mbit] per UE: {K} value(s){where}, or one number for every UE",
        )


def check_no_fly(src: str, study: "Study") -> None:
    """solver.no_fly needs the cvxpy backend, SCA techniques only, and q_0, q_F at least
    r_safe (:func:`no_fly_safe_radius`) from every zone's centre: they are fixed points of
    the trajectory, and the restriction asks r_safe of every point, so a q_0 or q_F nearer
    than that makes every subproblem infeasible (docs/design.md section 9)."""
    zones = study.solver.no_fly
    if not zones:
        return
    if study.solver.backend != "cvxpy":
        raise bad_value(
            src,
            "solver.no_fly",
            [list(z) for z in zones],
            "no zone with solver.backend = 'direct' (a no-fly zone is a constraint of "
            "the cvxpy backend: set solver.backend = 'cvxpy')",
        )
    for name, what in (
        ("low_complexity", "Algorithm 2"),
        ("low_complexity_speed", "Algorithm 2's path, optimised"),
    ):
        if name in study.techniques:
            raise ConfigError(
                f"{src}: techniques: {name!r} ({what}) ignores solver.no_fly; remove it or "
                f"the zones"
            )
    for i, (x, y, r) in enumerate(zones):
        r_safe = no_fly_safe_radius(r, study.scenario.Delta_max)
        for name in ("q_0", "q_F"):
            p = getattr(study.scenario, name)
            if math.hypot(p[0] - x, p[1] - y) < r_safe:
                raise bad_value(
                    src,
                    f"solver.no_fly[{i}]",
                    [x, y, r],
                    f"a zone whose centre is at least sqrt(r^2 + (Delta_max/2)^2) = "
                    f"{r_safe:.4g} m from scenario.{name} = {list(p)} (the trajectory's "
                    f"points keep that distance, docs/design.md section 9)",
                )


def closest_keys(key: str, valid: list[str]) -> list[str]:
    """The valid key closest to ``key``: an exact case-insensitive match first, else difflib."""
    same = [v for v in valid if v.lower() == key.lower()]
    if same:
        return same[:1]
    low = {v.lower(): v for v in valid}
    return [low[m] for m in difflib.get_close_matches(key.lower(), list(low), n=1)]


def coerce_table(src: str, section: str, cls, table: dict, base):
    names = {f.name: f for f in fields(cls)}
    out = {}
    for key, v in table.items():
        full = f"{section}.{key}" if section else key
        if key not in names:
            near = closest_keys(key, list(names))
            hint = f" (did you mean {section + '.' if section else ''}{near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key {full!r}{hint}")
        default = getattr(base, key)
        if key in ("q_0", "q_F"):
            out[key] = check_point(src, full, v)
        elif key == "q_U":
            out[key] = check_points(src, full, v, allow_empty=False)
        elif key == "q_I":
            out[key] = check_points(src, full, v, allow_empty=True)
        elif key == "no_fly":
            out[key] = check_zones(src, full, v)
        elif key == "chi_mbit":
            out[key] = check_chi(src, full, v)
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise bad_value(src, full, v, "a string")
            if key in CHOICES and v not in CHOICES[key]:
                raise bad_value(src, full, v, "one of " + ", ".join(CHOICES[key]))
            out[key] = v
        elif isinstance(default, int) and not isinstance(default, bool):
            out[key] = check_number(src, full, v, True)
        elif isinstance(default, float):  # 0, 0.0 and -0.0 are one value (and one case id)
            out[key] = float(check_number(src, full, v, False)) + 0.0
        else:  # pragma: no cover - every field is covered above
            out[key] = v
    return dataclasses.replace(base, **out)


def validate_scenario(src: str, sc: Scenario) -> Scenario:
    """Cross-field checks of the physics (LoS probabilities, heights)."""
    import numpy as np

    from pipeline.model.channel import los_probability  # local: the study checks stay import-light

    if sc.H_I >= sc.H_A:
        raise bad_value(
            src, "scenario.H_I", sc.H_I, f"an IRS height below the UAV altitude H_A = {sc.H_A}"
        )
    if sc.H_U >= sc.H_A:
        raise bad_value(
            src, "scenario.H_U", sc.H_U, f"a UE height below the UAV altitude H_A = {sc.H_A}"
        )
    for key in ("theta_U", "theta_I"):
        th = getattr(sc, key)
        if not 0.0 < th <= 90.0:
            raise bad_value(src, f"scenario.{key}", th, "an elevation angle in (0, 90] degrees")
    for i, (a, b, th) in enumerate(((sc.a_U, sc.b_U, sc.theta_U), (sc.a_I, sc.b_I, sc.theta_I))):
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            p = float(los_probability(th, a, b))
        name = "U" if i == 0 else "I"
        if not (0.0 < p <= 1.0) or not math.isfinite(p):
            raise ConfigError(
                f"{src}: scenario.a_{name}/b_{name}/theta_{name} give LoS probability "
                f"p_{name} = {p!r}; expected a value in (0, 1]"
            )
    from pipeline.study.physics import physics_problem

    problem = physics_problem(sc, cause_finder(sc, SolverOptions()))
    if problem is not None:
        raise ConfigError(
            f"{src}: {problem}; expected values for which the model's quantities are finite and > 0"
        )
    return sc


def cause_finder(sc: Scenario, opt: SolverOptions):
    """``cause(fails, keys)`` for the load-time checks (study/physics.py, study/limits.py): the keys
    among ``keys`` ("scenario.X", "solver.X") that differ from their default and whose reset
    to the default alone makes ``fails(scenario, solver)`` false, as "key = value, ...";
    failing that, every key of ``keys`` that differs from its default."""
    objs: dict[str, Scenario | SolverOptions] = {"scenario": sc, "solver": opt}
    defaults: dict[str, Scenario | SolverOptions] = {
        "scenario": Scenario(),
        "solver": SolverOptions(),
    }

    def cause(fails, keys) -> str:
        changed = [
            k
            for k in keys
            if getattr(objs[k.split(".")[0]], k.split(".")[1])
            != getattr(defaults[k.split(".")[0]], k.split(".")[1])
        ]
        fixing = []
        for key in changed:
            sec, name = key.split(".")
            trial = dict(objs)
            trial[sec] = dataclasses.replace(objs[sec], **{name: getattr(defaults[sec], name)})
            try:
                still = fails(trial["scenario"], trial["solver"])
            except Exception:  # noqa: BLE001 - a reset that breaks the model fixes nothing
                still = True
            if not still:
                fixing.append(key)
        chosen = fixing or changed or list(keys)
        return ", ".join(
            f"{k} = {show_value(getattr(objs[k.split('.')[0]], k.split('.')[1]))}" for k in chosen
        )

    return cause
