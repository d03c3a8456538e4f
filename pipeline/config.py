"""Typed, validated configuration: Scenario, SolverOptions, Study (docs/design.md sections 1-2).

A study TOML only overrides defaults.  Every problem with the input raises
:class:`ConfigError` with one line naming the file, the key, what was given and what is
allowed; the CLI prints it and exits 2.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from .jsonvalues import plain


class ConfigError(ValueError):
    """Bad input: the message is one line naming the source, the key and what is allowed."""


@dataclass(frozen=True)
class Scenario:
    """Every value the model uses.  Paper Sec. V unless marked [ours] (README, docs/design.md section 2)."""

    # geometry
    H_A: float = 100.0  # UAV altitude [m]
    H_I: float = 20.0  # IRS height [m]
    H_U: float = 0.0  # UE height [m]
    q_0: tuple = (0.0, 0.0)  # initial UAV position [m]
    q_F: tuple = (100.0, 100.0)  # final UAV position [m]
    q_U: tuple = ((10.0, 70.0), (70.0, 10.0), (90.0, 60.0))  # UE positions [m] [ours]
    q_I: tuple = ((15.0, 75.0), (65.0, 5.0), (75.0, 5.0), (95.0, 55.0))  # IRS positions [m] [ours]
    M: int = 500  # IRS elements per IRS [-]
    # probabilistic LoS model, eq. (6)
    a_U: float = 30.0
    b_U: float = 0.15
    a_I: float = 15.0
    b_I: float = 0.18
    theta_U: float = 60.0  # fixed average UAV-UE elevation [deg]
    theta_I: float = 54.2  # fixed average UAV-IRS elevation [deg]
    # channel
    beta_0: float = 0.01  # path loss at the reference distance [-]
    alpha_I: float = 2.2  # UAV-IRS path-loss exponent [-]
    alpha_U: float = 2.5  # UAV-UE path-loss exponent [-]
    alpha: float = 3.0  # IRS-UE path-loss exponent [-]
    kappa_I: float = 30.0  # UAV-IRS Rician K-factor [-]
    kappa_U: float = 10.0  # UAV-UE Rician K-factor [-]
    kappa: float = 5.0  # IRS-UE Rician K-factor [-]
    sigma2_dBm_Hz: float = -174.0  # noise spectral density [dBm/Hz]
    B: float = 1e6  # bandwidth [Hz]
    P_c: float = 0.1  # UAV transmit power [W] [ours: 20 dBm as in Zeng, Xu & Zhang 2019]
    E_C2: str = "paper"  # E[C^2] option: "paper" (mu_I^2 + 1) or "exact" [ours]
    # flight
    Delta_max: float = 1.0  # maximum segment length [m]
    V_max: float = 30.0  # maximum speed [m/s]
    # rotary-wing power model, Table I
    P_0: float = 79.86  # blade profile power [W]
    P_i: float = 88.63  # induced power [W]
    U_tip: float = 120.0  # rotor blade tip speed [m/s]
    v_0: float = 4.03  # mean rotor induced velocity in hover [m/s]
    d_0: float = 0.6  # fuselage drag ratio [-]
    rho: float = 1.225  # air density [kg/m^3]
    s: float = 0.05  # rotor solidity [-]
    A_p: float = 0.503  # rotor disc area [m^2]

    @property
    def K(self) -> int:
        return len(self.q_U)

    @property
    def W(self) -> int:
        return len(self.q_I)

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))


@dataclass(frozen=True)
class SolverOptions:
    """SCA loop settings (Algorithm 1) and path discretization."""

    epsilon: float = 1e-4  # stop when E_tot decreases by a fraction below this [-]
    max_iterations: int = 100  # SCA iteration cap [-]
    chi_mbit: float = 0.0  # data margin chi of Sec. III-B: constraint Q + chi [Mbit]
    N_headroom: float = 0.25  # extra segments beyond the initial path's minimum, fraction [-]
    N_hover: int = 4  # segments per hover point of the initial path [-]
    tsp_heuristic_above: int = 10  # exact open-path TSP up to this many points [-]
    g_rule: str = "min_f"  # low complexity g_k(f): "min_f" = min(f_k, 1) (the paper's) [-]
    moving_share: str = "best_rate"  # low complexity moving-time rule: "best_rate" | "equal"
    #: formulation of the SCA subproblems: "direct" (Clarabel's standard form assembled by
    #: hand, solvers/problems.py) or "cvxpy" (cvxpy atoms, solvers/cvxpy_problems.py)
    backend: str = "direct"
    #: start of Algorithm 1: "paper" (hover and transmit at the UEs, Sec. V) or
    #: "low_complexity" (Algorithm 2's plan resampled onto the N segments)
    initial: str = "paper"
    #: between SCA iterations of Algorithm 1: "extrapolation" tries the point beyond the last
    #: two iterates, made feasible and verified, and keeps it when E_tot is lower
    #: (solvers/extrapolate.py); "none" is the paper's plain Algorithm 1
    acceleration: str = "extrapolation"
    #: coarse-to-fine in N: Algorithm 1 first on segments that merge this many of the
    #: initial point's, then on the problem's N from that result resampled (solvers/coarse.py);
    #: 1 solves at N only [-]
    coarse_to_fine: int = 4
    #: circular no-fly zones, each (x [m], y [m], radius [m]); cvxpy backend only
    #: (docs/design.md section 9)
    no_fly: tuple = ()
    #: path discretization of Algorithm 1: "paper" solves at the initial N only; "converged"
    #: refines N (x1.5) until the path budget N Delta_max is slack and E_tot settles
    #: (solvers/refine.py, docs/design.md section 5)
    discretization: str = "paper"
    N_max: int = 2500  # largest N a "converged" refinement may reach [-] (README, Limits)

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))


@dataclass(frozen=True)
class RateCurve:
    """Fig. 2 (SISU rate check) settings: UAV on y = 0 between x_min and x_max."""

    x_min: float = 0.0  # [m]
    x_max: float = 500.0  # [m]
    points: int = 51  # UAV positions [-]
    draws: int = 2000  # Monte Carlo draws per position [-]
    seed: int = 20210805  # Monte Carlo seed [-]

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))


@dataclass(frozen=True)
class VerifySettings:
    """``[verify]``: how ``python -m pipeline verify`` flies each plan through instantaneous
    channels (:mod:`pipeline.delivery`).  ``los`` and ``blockage`` list the models; every
    combination is one verification of each case."""

    flights: int = 1000  # simulated flights per case [-]
    los: tuple = ("fixed",)  # "fixed" (p_U, p_I at theta_U, theta_I) | "geometric" (eq. (6) at q[n])
    blockage: tuple = ("independent",)  # "independent" (per segment) | "static" (per grid cell)
    blockage_cell_m: float = 10.0  # side of a static-blockage cell [m]
    seed: int = 20210806  # [-] flights of block b use child b of SeedSequence(seed)

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))

    def settings(self) -> list[dict]:
        """One dict per verification (los x blockage), the settings its id hashes; the cell
        size only where blockage is static (it changes nothing else)."""
        return [{"flights": self.flights, "los": los, "blockage": bl, "seed": self.seed,
                 "blockage_cell_m": self.blockage_cell_m if bl == "static" else None}
                for los in self.los for bl in self.blockage]


@dataclass(frozen=True)
class Deployments:
    """``[deployments]`` of a ``kind = "deployments"`` study: ``count`` random layouts of K UEs
    and W IRSs in the area [0, area_m[0]] x [0, area_m[1]] (pipeline/deployments.py draws
    deployment i from ``numpy.random.default_rng([seed, i])``)."""

    count: int = 20  # deployments [-]
    seed: int = 1  # [-]
    K: int = 3  # UEs per deployment [-]
    W: int = 4  # IRSs per deployment [-]
    area_m: tuple = (100.0, 100.0)  # [m] width (x) and depth (y) of the area, from the origin
    placement: str = "near_ue"  # "near_ue": each IRS within near_ue_radius_m of a random UE; "uniform"
    near_ue_radius_m: float = 15.0  # [m]


@dataclass(frozen=True)
class Study:
    """A study file: title, figure, techniques x sweep, and overrides (docs/design.md section 1)."""

    name: str
    title: str = ""
    figure: str = ""
    kind: str = "sca"  # "sca" (cases = techniques x Q sweep), "rate" (Fig. 2) or "map" (no cases)
    techniques: tuple = ()
    Q_mbit: tuple = ()  # per-UE data constraint, the same for all UEs [Mbit]
    scenario: Scenario = field(default_factory=Scenario)
    solver: SolverOptions = field(default_factory=SolverOptions)
    rate: RateCurve = field(default_factory=RateCurve)
    verify: VerifySettings = field(default_factory=VerifySettings)
    deployments: Deployments = field(default_factory=Deployments)  # kind = "deployments" only
    source: str = ""  # path of the study file
    #: the ``[sweep]`` axes other than Q_mbit, in file order: ``(("solver.N_headroom",
    #: (0.0, 0.5)), ...)``, each value validated like the key itself
    axes: tuple = ()

    def grid(self) -> list[tuple[tuple, Scenario, SolverOptions]]:
        """Every point of the product of :attr:`axes` (the last axis varies fastest): its
        ``((key, value), ...)`` and the scenario and solver options it gives.  One point,
        ``((), scenario, solver)``, for a study without axes."""
        import itertools

        points = []
        for combo in itertools.product(*(vals for _, vals in self.axes)):
            chosen = tuple(zip((k for k, _ in self.axes), combo))
            sc = {k.split(".", 1)[1]: v for k, v in chosen if k.startswith("scenario.")}
            opt = {k.split(".", 1)[1]: v for k, v in chosen if k.startswith("solver.")}
            points.append((chosen, dataclasses.replace(self.scenario, **sc),
                           dataclasses.replace(self.solver, **opt)))
        return points


# ----------------------------------------------------------------------------- validation

# a_U, b_U, a_I, b_I are not range-checked on their own: what must hold is that the LoS
# probability they give is in (0, 1] (validate_scenario), which is the physical requirement.
_POSITIVE = {"H_A", "M", "beta_0", "alpha_I", "alpha_U", "alpha", "B", "P_c", "Delta_max",
             "V_max", "P_0", "P_i", "U_tip", "v_0", "d_0", "rho", "s", "A_p",
             "epsilon", "max_iterations", "N_hover", "points", "draws", "N_max",
             "coarse_to_fine"}
_NONNEG = {"H_I", "H_U", "kappa_I", "kappa_U", "kappa", "chi_mbit", "N_headroom",
           "tsp_heuristic_above", "seed"}
_CHOICES = {"E_C2": ("paper", "exact"), "g_rule": ("min_f",),
            "moving_share": ("best_rate", "equal"), "kind": ("sca", "rate", "map", "deployments"),
            "placement": ("near_ue", "uniform"),
            "backend": ("direct", "cvxpy"), "initial": ("paper", "low_complexity"),
            "acceleration": ("extrapolation", "none"),
            "discretization": ("paper", "converged")}


def _show(v: Any) -> str:
    """repr of a given value, with an integer of more than 20 digits shortened."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**20:
        digits = len(str(abs(v)))
        return f"{'-' if v < 0 else ''}{str(abs(v))[:3]}...({digits} digits)"
    if isinstance(v, (list, tuple)):
        shown = [_show(x) for x in v[:3]] + ([f"... ({len(v)} items)"] if len(v) > 4 else
                                            [_show(x) for x in v[3:]])
        return f"[{', '.join(shown)}]"  # as written in TOML
    return repr(v)


def _err(src: str, key: str, given: Any, allowed: str) -> ConfigError:
    return ConfigError(f"{src}: {key} = {_show(given)} is not allowed; expected {allowed}")


def _as_float(src, key, v, given=None) -> float:
    """float(v), or a ConfigError for an integer beyond the float range (about 1.8e308)."""
    try:
        return float(v)
    except OverflowError:
        raise _err(src, key, v if given is None else given,
                   "a number within the float range (magnitude below 1.8e308)") from None


def _check_number(src, key, v, want_int: bool):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(src, key, v, "an integer" if want_int else "a number")
    _as_float(src, key, v)
    if want_int and not isinstance(v, int):
        if float(v).is_integer():
            v = int(v)
        else:
            raise _err(src, key, v, "an integer")
    if not math.isfinite(v):
        raise _err(src, key, v, "a finite number")
    name = key.rsplit(".", 1)[-1].split("[", 1)[0]  # "scenario.M" -> "M"
    if name in _POSITIVE and not v > 0:
        raise _err(src, key, v, "a value > 0")
    if name in _NONNEG and not v >= 0:
        raise _err(src, key, v, "a value >= 0")
    return v


def _check_point(src, key, v):
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in v)):
        raise _err(src, key, v, "a 2-D point [x, y] in metres")
    if not all(math.isfinite(_as_float(src, key, c, given=v)) for c in v):
        raise _err(src, key, v, "a 2-D point with finite coordinates")
    return (float(v[0]), float(v[1]))


def _check_points(src, key, v, allow_empty: bool):
    if not isinstance(v, (list, tuple)):
        raise _err(src, key, v, "a list of 2-D points [[x, y], ...] in metres")
    if not v and not allow_empty:
        raise _err(src, key, v, "a non-empty list of 2-D points [[x, y], ...]")
    return tuple(_check_point(src, f"{key}[{i}]", p) for i, p in enumerate(v))


def _check_zones(src, key, v):
    """solver.no_fly: a list of circles [[x, y, r], ...] [m], r > 0."""
    from .limits import LENGTH_MAX_M, NO_FLY_MAX  # local: config must stay import-light

    if not isinstance(v, (list, tuple)):
        raise _err(src, key, v, "a list of circles [[x, y, radius], ...] in metres")
    if len(v) > NO_FLY_MAX:
        raise _err(src, key, v, f"at most {NO_FLY_MAX} zones (pipeline/limits.py)")
    zones = []
    for i, z in enumerate(v):
        if (not isinstance(z, (list, tuple)) or len(z) != 3
                or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in z)
                or not all(math.isfinite(_as_float(src, f"{key}[{i}]", c, given=z)) for c in z)
                or not z[2] > 0
                or not all(abs(c) <= LENGTH_MAX_M for c in z)):  # else the margins overflow
            raise _err(src, f"{key}[{i}]", z, f"a circle [x, y, radius] in metres, finite, "
                       f"radius > 0, each within {LENGTH_MAX_M:g} m (README, Limits)")
        zones.append(tuple(float(c) for c in z))
    return tuple(zones)


def no_fly_safe_radius(r: float, Delta_max: float) -> float:
    """r_safe = sqrt(r^2 + (Delta_max / 2)^2) [m]: the distance from a no-fly zone's centre
    that the cvxpy backend asks of every trajectory point, so that a chord of length <=
    Delta_max [m] between two such points stays outside the circle of radius r [m]
    (docs/design.md section 9)."""
    return math.hypot(r, Delta_max / 2.0)


def check_no_fly(src: str, study: "Study") -> None:
    """solver.no_fly needs the cvxpy backend, SCA techniques only, and q_0, q_F at least
    r_safe (:func:`no_fly_safe_radius`) from every zone's centre: they are fixed points of
    the trajectory, and the restriction asks r_safe of every point, so a q_0 or q_F nearer
    than that makes every subproblem infeasible (docs/design.md section 9)."""
    zones = study.solver.no_fly
    if not zones:
        return
    if study.solver.backend != "cvxpy":
        raise _err(src, "solver.no_fly", [list(z) for z in zones],
                   "no zone with solver.backend = 'direct' (a no-fly zone is a constraint of "
                   "the cvxpy backend: set solver.backend = 'cvxpy')")
    if "low_complexity" in study.techniques:
        raise ConfigError(f"{src}: techniques: 'low_complexity' (Algorithm 2) ignores "
                          f"solver.no_fly; remove it or the zones")
    for i, (x, y, r) in enumerate(zones):
        r_safe = no_fly_safe_radius(r, study.scenario.Delta_max)
        for name in ("q_0", "q_F"):
            p = getattr(study.scenario, name)
            if math.hypot(p[0] - x, p[1] - y) < r_safe:
                raise _err(src, f"solver.no_fly[{i}]", [x, y, r],
                           f"a zone whose centre is at least sqrt(r^2 + (Delta_max/2)^2) = "
                           f"{r_safe:.4g} m from scenario.{name} = {list(p)} (the trajectory's "
                           f"points keep that distance, docs/design.md section 9)")


def _closest(key: str, valid: list[str]) -> list[str]:
    """The valid key closest to ``key``: an exact case-insensitive match first, else difflib."""
    same = [v for v in valid if v.lower() == key.lower()]
    if same:
        return same[:1]
    low = {v.lower(): v for v in valid}
    return [low[m] for m in difflib.get_close_matches(key.lower(), list(low), n=1)]


def _coerce(src: str, section: str, cls, table: dict, base):
    names = {f.name: f for f in fields(cls)}
    out = {}
    for key, v in table.items():
        full = f"{section}.{key}" if section else key
        if key not in names:
            near = _closest(key, list(names))
            hint = f" (did you mean {section + '.' if section else ''}{near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key {full!r}{hint}")
        default = getattr(base, key)
        if key in ("q_0", "q_F"):
            out[key] = _check_point(src, full, v)
        elif key == "q_U":
            out[key] = _check_points(src, full, v, allow_empty=False)
        elif key == "q_I":
            out[key] = _check_points(src, full, v, allow_empty=True)
        elif key == "no_fly":
            out[key] = _check_zones(src, full, v)
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise _err(src, full, v, "a string")
            if key in _CHOICES and v not in _CHOICES[key]:
                raise _err(src, full, v, "one of " + ", ".join(_CHOICES[key]))
            out[key] = v
        elif isinstance(default, int) and not isinstance(default, bool):
            out[key] = _check_number(src, full, v, True)
        elif isinstance(default, float):  # 0 and 0.0 are one value (and one case id)
            out[key] = float(_check_number(src, full, v, False))
        else:  # pragma: no cover - every field is covered above
            out[key] = v
    return dataclasses.replace(base, **out)


def validate_scenario(src: str, sc: Scenario) -> Scenario:
    """Cross-field checks of the physics (LoS probabilities, heights)."""
    import numpy as np

    from .model.channel import los_probability  # local: config must stay import-light

    if sc.H_I >= sc.H_A:
        raise _err(src, "scenario.H_I", sc.H_I, f"an IRS height below the UAV altitude H_A = {sc.H_A}")
    if sc.H_U >= sc.H_A:
        raise _err(src, "scenario.H_U", sc.H_U, f"a UE height below the UAV altitude H_A = {sc.H_A}")
    for key in ("theta_U", "theta_I"):
        th = getattr(sc, key)
        if not 0.0 < th <= 90.0:
            raise _err(src, f"scenario.{key}", th, "an elevation angle in (0, 90] degrees")
    for i, (a, b, th) in enumerate(((sc.a_U, sc.b_U, sc.theta_U), (sc.a_I, sc.b_I, sc.theta_I))):
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            p = float(los_probability(th, a, b))
        name = "U" if i == 0 else "I"
        if not (0.0 < p <= 1.0) or not math.isfinite(p):
            raise ConfigError(f"{src}: scenario.a_{name}/b_{name}/theta_{name} give LoS probability "
                              f"p_{name} = {p!r}; expected a value in (0, 1]")
    from .physics_checks import physics_problem

    problem = physics_problem(sc, _cause_finder(sc, SolverOptions()))
    if problem is not None:
        raise ConfigError(f"{src}: {problem}; expected values for which the model's quantities "
                          f"are finite and > 0")
    return sc


def _cause_finder(sc: Scenario, opt: SolverOptions):
    """``cause(fails, keys)`` for the load-time checks (physics_checks.py, limits.py): the keys
    among ``keys`` ("scenario.X", "solver.X") that differ from their default and whose reset
    to the default alone makes ``fails(scenario, solver)`` false, as "key = value, ...";
    failing that, every key of ``keys`` that differs from its default."""
    objs = {"scenario": sc, "solver": opt}
    defaults = {"scenario": Scenario(), "solver": SolverOptions()}

    def cause(fails, keys) -> str:
        changed = [k for k in keys if getattr(objs[k.split(".")[0]], k.split(".")[1])
                   != getattr(defaults[k.split(".")[0]], k.split(".")[1])]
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
        return ", ".join(f"{k} = {_show(getattr(objs[k.split('.')[0]], k.split('.')[1]))}"
                         for k in chosen)

    return cause


def _parse_value(text: str, key: str):
    """The one TOML value of ``--set KEY=TEXT``; anything after it (a second line, a second
    key) is an error, not silently dropped."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        # a bare word is taken as a string: --set scenario.E_C2=exact
        if text and all(c.isalnum() or c in "_-." for c in text):
            return text
        raise ConfigError(f"--set {key}={text!r}: the value is not valid TOML") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"--set {key}=...: the value is not usable ({str(e).split(';')[0]})") from None
    if set(parsed) != {"v"}:
        raise ConfigError(f"--set {key}={text!r}: expected one TOML value, but there is more "
                          f"after it (one --set per key)")
    return parsed["v"]


def apply_overrides(doc: dict, overrides: list[str]) -> dict:
    """Apply ``--set KEY=VALUE`` (VALUE in TOML syntax) to a parsed study document.

    A table value merges key by key into the study's table of that name
    (``--set 'scenario={M=100}'`` changes M only); every key is validated as usual."""
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in doc.items()}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. scenario.P_c=0.05")
        key, text = item.split("=", 1)
        key = key.strip()
        value = _parse_value(text.strip(), key)
        parts = key.split(".")
        if len(parts) == 1:
            if isinstance(value, dict) and isinstance(doc.get(parts[0]), dict):
                doc[parts[0]].update(value)
            else:
                doc[parts[0]] = value
        elif len(parts) == 2:
            doc.setdefault(parts[0], {})
            if not isinstance(doc[parts[0]], dict):
                raise ConfigError(f"--set {key}: {parts[0]!r} is not a table")
            doc[parts[0]][parts[1]] = value
        elif len(parts) == 3 and parts[0] == "sweep":  # sweep.solver.N_headroom=[0, 1]
            doc.setdefault("sweep", {})
            if not isinstance(doc["sweep"], dict):
                raise ConfigError(f"--set {key}: 'sweep' is not a table")
            sec = doc["sweep"].setdefault(parts[1], {})
            if not isinstance(sec, dict):
                raise ConfigError(f"--set {key}: 'sweep.{parts[1]}' is not a table")
            sec[parts[2]] = value
        else:
            raise ConfigError(f"--set {key}: keys have at most one dot (section.key), or two "
                              f"for a sweep axis (sweep.solver.KEY, sweep.scenario.KEY)")
    return doc


_TOP = {"title", "figure", "kind", "techniques", "sweep", "scenario", "solver", "rate", "verify",
        "deployments"}

#: the models of [verify] los and blockage (pipeline.delivery.LOS_MODELS, BLOCKAGE_MODELS,
#: kept equal by a test; config stays import-light)
VERIFY_MODELS = {"los": ("fixed", "geometric"), "blockage": ("independent", "static")}


def verify_from_dict(src: str, table: dict, base: VerifySettings | None = None) -> VerifySettings:
    """A validated :class:`VerifySettings` from a ``[verify]`` table (or the command line's
    settings, ``src`` naming where they came from); ``los``/``blockage`` take one model name
    or a list of them."""
    from .limits import BLOCKAGE_CELL_MIN_M, MAX_FLIGHTS  # local: config stays import-light

    table = dict(table)
    models = {}
    for key, allowed in VERIFY_MODELS.items():
        if key in table:
            v = table.pop(key)
            vals = [v] if isinstance(v, str) else v
            if (not isinstance(vals, list) or not vals
                    or not all(isinstance(x, str) and x in allowed for x in vals)
                    or len(set(vals)) != len(vals)):
                raise _err(src, f"verify.{key}", v, f"one of {', '.join(allowed)}, or a list of "
                                                    f"distinct ones")
            models[key] = tuple(vals)
    out = _coerce(src, "verify", VerifySettings, table, base or VerifySettings())
    if out.flights < 2 or out.flights > MAX_FLIGHTS:
        raise _err(src, "verify.flights", out.flights,
                   f"an integer from 2 to {MAX_FLIGHTS:,} (a standard error needs two flights)")
    if not out.blockage_cell_m >= BLOCKAGE_CELL_MIN_M:
        raise _err(src, "verify.blockage_cell_m", out.blockage_cell_m,
                   f"a value >= {BLOCKAGE_CELL_MIN_M:g} [m]")
    return dataclasses.replace(out, **models)

#: the figures the report can draw (pipeline/report: FIGURE_SOURCES, kept equal by a test),
#: each with the kind of study it is drawn from.  A study's ``figure`` is one of them or "".
FIGURES = {"fig1": "map", "fig2": "rate", "fig3": "sca", "fig4": "sca", "fig5": "sca",
           "fig6": "sca", "fig7": "sca", "convergence": "sca", "discretization": "sca",
           "fig7_converged": "sca"}


def _check_figure(src: str, figure: str, kind: str) -> None:
    if not figure:
        return
    if figure not in FIGURES:
        near = difflib.get_close_matches(figure, list(FIGURES), n=1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        raise ConfigError(f"{src}: figure = {figure!r} is not a figure the report draws{hint}; "
                          f"allowed: {', '.join(FIGURES)}, or none (leave it out)")
    if FIGURES[figure] != kind:
        raise ConfigError(f"{src}: figure = {figure!r} is drawn from a kind = "
                          f"{FIGURES[figure]!r} study, but this study has kind = {kind!r}")


#: a study's name is its folder under --out: letters, digits, '_', '.', '-', and not '.' or '..'
_STUDY_NAME = re.compile(r"[A-Za-z0-9_.-]+")


#: names under ``--out`` that are not study folders: the figures folder and the report's files
#: (the claim locks live in ``.claims``, excluded with every name starting with a dot)
RESERVED_NAMES = ("figures", "report.md", "energy_table.md", "energy_table.csv")


def check_study_name(name: str, src: str) -> None:
    """A study name (the file stem) that is a safe folder name under ``--out``, else
    :class:`ConfigError`."""
    if not _STUDY_NAME.fullmatch(name) or name.startswith("."):
        raise ConfigError(f"{src}: study name {name!r} (the file name without .toml) is not "
                          f"allowed; expected letters, digits, '_', '.' or '-', not starting "
                          f"with '.' (hidden folders such as .claims are the pipeline's)")
    if name in RESERVED_NAMES:
        raise ConfigError(f"{src}: study name {name!r} is reserved: <out>/{name} holds the "
                          f"pipeline's own output ({', '.join(RESERVED_NAMES)})")


def study_from_dict(doc: dict, name: str, src: str) -> Study:
    """Build a validated :class:`Study` from a parsed TOML document."""
    from .techniques import NAMES as TECHNIQUES

    check_study_name(name, src)
    for key in doc:
        if key not in _TOP:
            near = _closest(key, sorted(_TOP))
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key {key!r}{hint}")
    kw: dict[str, Any] = {"name": name, "source": src}
    for key in ("title", "figure", "kind"):
        if key in doc:
            if not isinstance(doc[key], str):
                raise _err(src, key, doc[key], "a string")
            if key in _CHOICES and doc[key] not in _CHOICES[key]:
                raise _err(src, key, doc[key], "one of " + ", ".join(_CHOICES[key]))
            kw[key] = doc[key]
    for section in ("scenario", "solver", "rate", "sweep", "verify", "deployments"):
        if section in doc and not isinstance(doc[section], dict):
            raise _err(src, section, doc[section], f"a [{section}] table")
    techniques = doc.get("techniques", [])
    if not isinstance(techniques, list) or not all(isinstance(t, str) for t in techniques):
        raise _err(src, "techniques", techniques, "a list of technique names")
    for t in techniques:
        if t not in TECHNIQUES:
            near = difflib.get_close_matches(t, TECHNIQUES, n=1)
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise ConfigError(f"{src}: techniques: unknown technique {t!r}{hint}; "
                              f"allowed: {', '.join(TECHNIQUES)}")
    if len(set(techniques)) != len(techniques):  # a repeat would be the same cases again
        t = next(t for i, t in enumerate(techniques) if t in techniques[:i])
        raise ConfigError(f"{src}: techniques: {t!r} is given twice")
    kw["techniques"] = tuple(techniques)
    sweep = doc.get("sweep", {})
    Q = sweep.get("Q_mbit", [])
    if not isinstance(Q, list):
        Q = [Q]
    kw["Q_mbit"] = tuple(float(_check_number(src, f"sweep.Q_mbit[{i}]", v, False)) for i, v in enumerate(Q))
    if any(q <= 0 for q in kw["Q_mbit"]):
        raise _err(src, "sweep.Q_mbit", Q, "data constraints > 0 Mbit")
    seen: set = set()
    for i, q in enumerate(kw["Q_mbit"]):  # as for every axis: a repeat is the same case again
        if q in seen:
            raise _err(src, f"sweep.Q_mbit[{i}]", Q[i], "values that do not repeat")
        seen.add(q)
    kw["scenario"] = _coerce(src, "scenario", Scenario, doc.get("scenario", {}), Scenario())
    kw["solver"] = _coerce(src, "solver", SolverOptions, doc.get("solver", {}), SolverOptions())
    kw["axes"] = _sweep_axes(src, sweep, doc, kw["scenario"], kw["solver"],
                             (len(kw["techniques"]), len(kw["Q_mbit"])))
    rate = _coerce(src, "rate", RateCurve, doc.get("rate", {}), RateCurve())
    if rate.x_max <= rate.x_min:
        raise _err(src, "rate.x_max", rate.x_max, f"a value > rate.x_min = {rate.x_min}")
    for key in ("points", "draws"):  # a curve needs two points, a standard error two draws
        if getattr(rate, key) < 2:
            raise _err(src, f"rate.{key}", getattr(rate, key), "an integer >= 2")
    kw["rate"] = rate
    kw["verify"] = verify_from_dict(src, doc.get("verify", {}))
    kw["deployments"] = _deployments(src, doc, kw.get("kind", "sca"))
    study = Study(**kw)
    _check_figure(src, study.figure, study.kind)
    if study.kind in ("sca", "deployments") and (not study.techniques or not study.Q_mbit):
        raise ConfigError(f"{src}: an SCA study needs 'techniques' and '[sweep] Q_mbit'")
    if study.axes and study.kind != "sca":
        raise ConfigError(f"{src}: sweep.{study.axes[0][0]}: only a kind = 'sca' study sweeps "
                          f"keys other than Q_mbit (this one has kind = {study.kind!r})")
    if study.kind == "deployments":
        _check_deployment_study(src, study)
        # every check of an SCA study's solver applies to each deployment (q_0, q_F and
        # Delta_max are the [scenario]'s, shared by all of them)
        check_no_fly(src, study)
        return study
    from .limits import cases_problem  # local: config must stay import-light

    too_many = cases_problem(src, len(study.techniques), len(study.Q_mbit),
                             [(k, len(v)) for k, v in study.axes])
    if too_many is not None:
        raise ConfigError(too_many)
    for axes, sc, opt in study.grid():  # every point of the sweep is checked like a study
        point = dataclasses.replace(study, scenario=sc, solver=opt, axes=())
        _check_sweep_point(point, axes)
    _check_refinement_axes(src, study)
    if study.kind == "map":  # a figure of the scenario itself (Fig. 1): nothing to solve
        extra = [k for k in ("techniques", "sweep", "rate", "solver", "verify") if k in doc]
        if extra:
            raise ConfigError(f"{src}: kind = 'map' has no cases; remove "
                              + ", ".join(f"'{k}'" for k in extra) + " (a map study takes "
                              "title, figure and [scenario] only)")
    return study


def _check_sweep_point(study: Study, axes: tuple) -> None:
    """The size limits and physics checks of one point of a study's sweep (``axes``: its
    ``((key, value), ...)``, empty without axes); a problem names the swept key(s) that
    cause it (raises :class:`ConfigError`)."""
    from .limits import study_size_problem

    src = study.source or study.name
    where = "" if not axes else (" (at " + ", ".join(f"sweep.{k} = {_show(v)}" for k, v in axes)
                                 + ")")
    try:
        # the size first: it bounds K and W, which the physics checks loop over
        too_big = study_size_problem(study, _cause_finder(study.scenario, study.solver))
        if too_big is not None:
            raise ConfigError(too_big)
        validate_scenario(src, study.scenario)
        check_no_fly(src, study)
        if "matching" in study.techniques and study.scenario.W == 0:
            raise ConfigError(f"{src}: techniques: 'matching' needs at least one IRS, but "
                              f"scenario.q_I is empty (use 'no_irs' for the benchmark without "
                              f"IRSs)")
    except ConfigError as e:
        if not where:
            raise
        raise ConfigError(f"{e}{where}") from None


#: solver keys that only the "converged" discretization reads (solvers/refine.py); with the
#: paper's discretization they do not determine a result (nor a case id, pipeline/cases.py)
REFINEMENT_KEYS = ("discretization", "N_max")


def _check_refinement_axes(src: str, study: Study) -> None:
    """A swept key that only the "converged" discretization reads, in a study none of whose
    points has it, would give one case per value, all the same (one id, one result):
    :class:`ConfigError` naming the key instead of silently running one case."""
    if any(opt.discretization != "paper" for _, _, opt in study.grid()):
        return
    for key, _ in study.axes:
        if key.split(".", 1)[1] in REFINEMENT_KEYS[1:]:  # the keys beside discretization
            raise ConfigError(f"{src}: sweep.{key}: only solver.discretization = 'converged' "
                              f"reads it, and no point of this study has that (its values "
                              f"would all be one case); set or sweep solver.discretization")


#: the sections whose keys ``[sweep]`` may sweep, with the dataclass of each
_SWEPT = {"scenario": Scenario, "solver": SolverOptions}


def _sweep_axes(src: str, sweep: dict, doc: dict, scenario: Scenario,
                solver: SolverOptions, sizes: tuple = (1, 1)) -> tuple:
    """The ``[sweep]`` axes other than ``Q_mbit``: ``scenario.KEY = [v, ...]`` or
    ``solver.KEY = [v, ...]`` (a dotted TOML key, so ``sweep = {"solver": {"KEY": [...]}}``,
    or a quoted one, ``"solver.KEY"``).  Every value is validated like ``[scenario] KEY`` /
    ``[solver] KEY``; a key may not be both swept and set in its own table, and a value may
    not repeat.  ``sizes``: (techniques, Q values); an axis that would take the study beyond
    the cases limit is refused before its values are checked (that check is quadratic in
    their number).  Returns ``((full key, (value, ...)), ...)`` in file order."""
    from .limits import cases_problem  # local: config must stay import-light

    flat: list[tuple[str, str, Any]] = []
    for key, v in sweep.items():
        if key == "Q_mbit":
            continue
        section, _, name = key.partition(".")
        if section in _SWEPT and isinstance(v, dict) and not name:
            flat += [(section, n, vals) for n, vals in v.items()]
        elif section in _SWEPT and name:
            flat.append((section, name, v))
        elif section in _SWEPT:  # sweep.scenario = 5: the section, but not a table
            raise _err(src, f"sweep.{key}", v, f"a table of lists, sweep.{key}.KEY = [v, ...]")
        else:
            near = _closest(key, ["Q_mbit", *_SWEPT])
            hint = f" (did you mean sweep.{near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key 'sweep.{key}'{hint}; the sweep takes "
                              f"Q_mbit and scenario.KEY or solver.KEY lists")
    axes, seen = [], set()
    for section, name, vals in flat:
        full = f"{section}.{name}"
        cls = _SWEPT[section]
        if name not in {f.name for f in fields(cls)}:
            near = _closest(name, [f.name for f in fields(cls)])
            hint = f" (did you mean sweep.{section}.{near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key 'sweep.{full}'{hint}")
        if full in seen:
            raise ConfigError(f"{src}: sweep.{full} is given twice")
        seen.add(full)
        if name in doc.get(section, {}):
            raise ConfigError(f"{src}: sweep.{full} is swept and also set in [{section}]; "
                              f"keep one of them")
        if not isinstance(vals, list) or not vals:
            raise _err(src, f"sweep.{full}", vals, f"a non-empty list of values of {full}")
        too_many = cases_problem(src, max(sizes[0], 1), max(sizes[1], 1),
                                 [(k, len(v)) for k, v in axes] + [(full, len(vals))])
        if too_many is not None:
            raise ConfigError(too_many)
        base = scenario if section == "scenario" else solver
        checked = []
        for i, v in enumerate(vals):
            one = _coerce(src, f"sweep.{section}", cls, {name: v}, base)
            value = getattr(one, name)
            if value in checked:
                raise _err(src, f"sweep.{full}[{i}]", v, "values that do not repeat")
            checked.append(value)
        axes.append((full, tuple(checked)))
    return tuple(axes)


def _deployments(src: str, doc: dict, kind: str) -> Deployments:
    """The checked ``[deployments]`` table (only with kind = "deployments", where it is
    required; q_U and q_I are then drawn, not given)."""
    from .limits import DEPLOYMENTS_MAX, LENGTH_MAX_M

    table = doc.get("deployments")
    if kind != "deployments":
        if table is not None:
            raise ConfigError(f"{src}: [deployments] needs kind = \"deployments\" (this study has "
                              f"kind = {kind!r})")
        return Deployments()
    if table is None:
        raise ConfigError(f"{src}: kind = \"deployments\" needs a [deployments] table (count, "
                          f"seed, K, W, area_m, placement)")
    given = [k for k in ("q_U", "q_I") if k in doc.get("scenario", {})]
    if given:
        raise ConfigError(f"{src}: scenario.{given[0]} is drawn per deployment in a kind = "
                          f"\"deployments\" study; remove it (K and W are set in [deployments])")
    table = dict(table)
    area = table.pop("area_m", None)
    dep = _coerce(src, "deployments", Deployments, table, Deployments())
    if area is not None:
        if (not isinstance(area, list) or len(area) != 2
                or any(isinstance(a, bool) or not isinstance(a, (int, float)) for a in area)):
            raise _err(src, "deployments.area_m", area, "[width, depth] in metres")
        if not all(math.isfinite(_as_float(src, "deployments.area_m", a, area)) and
                   0 < float(a) <= LENGTH_MAX_M for a in area):
            raise _err(src, "deployments.area_m", area,
                       f"two numbers > 0 and at most {LENGTH_MAX_M:g} m")
        dep = dataclasses.replace(dep, area_m=(float(area[0]), float(area[1])))
    if not 1 <= dep.count <= DEPLOYMENTS_MAX:
        raise _err(src, "deployments.count", dep.count,
                   f"an integer from 1 to {DEPLOYMENTS_MAX:,} (README, Limits)")
    if dep.seed < 0:
        raise _err(src, "deployments.seed", dep.seed, "an integer >= 0")
    if dep.K < 1:
        raise _err(src, "deployments.K", dep.K, "an integer >= 1")
    if dep.W < 0:
        raise _err(src, "deployments.W", dep.W, "an integer >= 0")
    if not dep.near_ue_radius_m > 0:
        raise _err(src, "deployments.near_ue_radius_m", dep.near_ue_radius_m, "a value > 0 [m]")
    return dep


def _check_deployment_study(src: str, study: Study) -> None:
    """Every deployment of the study checked like the scenario of an SCA study: the
    problem-size limits (K, W and the flight path of each drawn layout) and the physics."""
    from .deployments import scenarios
    from .limits import cases_problem, count_problem, study_size_problem

    dep = study.deployments
    if "matching" in study.techniques and dep.W == 0:
        raise ConfigError(f"{src}: techniques: 'matching' needs at least one IRS, but "
                          f"deployments.W = 0")
    # from the numbers alone, before any layout is drawn
    too_big = (count_problem(src, dep.K, dep.W, "deployments.K", "deployments.W")
               or cases_problem(src, len(study.techniques), len(study.Q_mbit),
                                [("deployments.count", dep.count)],
                                "lower deployments.count, or use fewer techniques or Q values"))
    if too_big is not None:
        raise ConfigError(too_big)
    for i, sc in enumerate(scenarios(study)):
        one = dataclasses.replace(study, kind="sca", scenario=sc)
        too_big = study_size_problem(one, lambda fails, keys: (
            f"deployment {i} (deployments.K = {sc.K}, deployments.W = {sc.W}, "
            f"deployments.area_m)"))
        if too_big is not None:
            raise ConfigError(too_big)
        validate_scenario(f"{src}: deployment {i}", sc)


def _bundled_studies() -> Path:
    """The folder of the study files shipped as package data, ``pipeline/studies/``.

    Found through :mod:`importlib.resources`, so an editable install and an installed wheel
    read the same files.  A package imported from a zip file has no such folder: the name
    then resolves to nothing and a study is given by its path."""
    res = resources.files(__package__ or "pipeline").joinpath("studies")
    return res if isinstance(res, Path) else Path(str(res))


STUDIES_DIR = _bundled_studies()

#: the studies of the paper's Figs. 1-7 (``run paper``); ``run all`` adds ours beyond the paper
#: (robustness, nofly, discretization, fig7_converged, ...), which take hours on 2 cores
PAPER_STUDIES = tuple(f"fig{i}" for i in range(1, 8))


def find_study(name_or_path: str) -> Path:
    """Resolve the name of a bundled study (``pipeline/studies/NAME.toml``) or a path to a
    study file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        if not p.is_file():
            raise ConfigError(f"{name_or_path}: no such study file")
        return p
    cand = STUDIES_DIR / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    known = sorted(x.stem for x in STUDIES_DIR.glob("*.toml"))
    raise ConfigError(f"unknown study {name_or_path!r}; studies: {', '.join(known) or '(none)'}")


def load_study(name_or_path: str, overrides: list[str] | None = None) -> Study:
    """Load, override and validate a study; raises :class:`ConfigError` on bad input."""
    path = find_study(name_or_path)
    src = str(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{src}: cannot read: {e}") from None
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ConfigError(f"{src}: malformed TOML: {str(e).split(';')[0]}") from None
    except RecursionError:
        raise ConfigError(f"{src}: malformed TOML: arrays or tables nested too deeply") from None
    try:
        doc = apply_overrides(doc, overrides or [])
        return study_from_dict(doc, path.stem, src)
    except RecursionError:  # a --set value nested thousands deep; no study key is nested so
        raise ConfigError(f"{src}: a value is nested too deeply (arrays of arrays of ...); "
                          f"no study key takes more than two levels") from None
