"""The study schema (docs/design.md sections 1-2): the typed, frozen dataclasses Scenario,
SolverOptions, RateCurve, VerifySettings, Deployments and Study, with their defaults (paper
Sec. V unless marked [ours]), and :class:`ConfigError`.

A study TOML only overrides defaults.  Every problem with the input raises
:class:`ConfigError` with one line naming the file, the key, what was given and what is
allowed; the CLI prints it and exits 2.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from pipeline.study.jsonvalues import plain


class ConfigError(ValueError):
    """Bad input: the message is one line naming the source, the key and what is allowed."""


def show_value(v: Any) -> str:
    """repr of a given value, with an integer of more than 20 digits shortened."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**20:
        digits = len(str(abs(v)))
        return f"{'-' if v < 0 else ''}{str(abs(v))[:3]}...({digits} digits)"
    if isinstance(v, (list, tuple)):
        shown = [show_value(x) for x in v[:3]] + (
            [f"... ({len(v)} items)"] if len(v) > 4 else [show_value(x) for x in v[3:]]
        )
        return f"[{', '.join(shown)}]"  # as written in TOML
    return repr(v)


@dataclass(frozen=True)
class Scenario:
    """Every value the model uses.  Paper Sec. V unless marked [ours] (README, docs/design.md
    section 2)."""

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
    #: data margin chi of Sec. III-B: the constraint becomes Q_k + chi_k [Mbit]; one number
    #: (every UE alike) or a tuple of K, one per UE (the reliability search's margins)
    chi_mbit: float | tuple = 0.0
    N_headroom: float = 0.25  # extra segments beyond the initial path's minimum, fraction [-]
    N_hover: int = 4  # segments per hover point of the initial path [-]
    tsp_heuristic_above: int = 10  # exact open-path TSP up to this many points [-]
    g_rule: str = "min_f"  # low complexity g_k(f): "min_f" = min(f_k, 1) (the paper's) [-]
    moving_share: str = "best_rate"  # low complexity moving-time rule: "best_rate" | "equal"
    #: formulation of the SCA subproblems: "direct" (Clarabel's standard form assembled by
    #: hand, solvers/problems.py) or "cvxpy" (cvxpy atoms, solvers/cvxpy_problems.py)
    backend: str = "direct"
    #: start of Algorithm 1: "paper" (hover and transmit at the UEs, Sec. V) or
    #: "low_complexity" (Algorithm 2's plan resampled onto the N segments) or
    #: "low_complexity_speed" (through that variant's transmit points, solvers/initial.py)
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

    def chi_per_ue(self, K: int) -> tuple:
        """The margin chi_k of each of K UEs [Mbit] (Sec. III-B): ``chi_mbit`` repeated K
        times when it is one number."""
        if isinstance(self.chi_mbit, tuple):
            return tuple(float(c) for c in self.chi_mbit)
        return (float(self.chi_mbit),) * K


@dataclass(frozen=True)
class RateCurve:
    """Fig. 2 (SISU rate check) settings: UAV on y = 0 between x_min and x_max."""

    x_min: float = 0.0  # [m]
    x_max: float = 500.0  # [m]
    points: int = 51  # UAV positions [-]
    draws: int = 2000  # Monte Carlo draws per position [-]
    seed: int = 20210805  # Monte Carlo seed [-]

    def positions(self):
        """[points x 2] UAV positions (x, 0) of the curve [m] (numpy, imported here: the
        schema itself stays numpy-free)."""
        import numpy as np

        x = np.linspace(self.x_min, self.x_max, self.points)
        return np.column_stack([x, np.zeros_like(x)])

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))


@dataclass(frozen=True)
class VerifySettings:
    """``[verify]``: how ``python -m pipeline verify`` flies each plan through instantaneous
    channels (:mod:`pipeline.model.delivery`).  ``los`` and ``blockage`` list the models; every
    combination is one verification of each case."""

    flights: int = 1000  # simulated flights per case [-]
    los: tuple = (
        "fixed",
    )  # "fixed" (p_U, p_I at theta_U, theta_I) | "geometric" (eq. (6) at q[n])
    blockage: tuple = ("independent",)  # "independent" (per segment) | "static" (per grid cell)
    blockage_cell_m: float = 10.0  # side of a static-blockage cell [m]
    seed: int = 20210806  # [-] flights of block b use child b of SeedSequence(seed)

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))

    def settings(self) -> list[dict]:
        """One dict per verification (los x blockage), the settings its id hashes; the cell
        size only where blockage is static (it changes nothing else)."""
        return [
            {
                "flights": self.flights,
                "los": los,
                "blockage": bl,
                "seed": self.seed,
                "blockage_cell_m": self.blockage_cell_m if bl == "static" else None,
            }
            for los in self.los
            for bl in self.blockage
        ]


@dataclass(frozen=True)
class Reliability:
    """``[reliability]``: make each case of an SCA study a search for the per-UE margins chi
    with which its plan meets Q with probability ``target`` (pipeline/study/reliability.py,
    docs/design.md section 12).  Every step's plan is verified under one LoS and blockage
    model (:mod:`pipeline.model.delivery`) on the search's flights (``seed``); the final plan
    again on fresh flights (``check_seed``)."""

    target: float = 0.95  # P(Q met) each UE must reach [-]
    flights: int = 2000  # simulated flights per verification [-]
    los: str = "geometric"  # "fixed" | "geometric" (eq. (6) at q[n])
    blockage: str = "static"  # "independent" (per segment) | "static" (per grid cell)
    blockage_cell_m: float = 10.0  # side of a static-blockage cell [m]
    seed: int = 20210807  # [-] the search's flights (the same at every step)
    check_seed: int = 20210808  # [-] the final check's fresh flights
    max_steps: int = 6  # plan-verify steps per case at most [-]

    def to_dict(self) -> dict:
        return plain(dataclasses.asdict(self))

    def settings(self, role: str) -> dict:
        """The verification settings (as :meth:`VerifySettings.settings` gives them, hashed
        into a verification's id) of the search's flights (``role`` "search") or of the
        final check's (``role`` "check")."""
        return {
            "flights": self.flights,
            "los": self.los,
            "blockage": self.blockage,
            "seed": self.seed if role == "search" else self.check_seed,
            "blockage_cell_m": self.blockage_cell_m if self.blockage == "static" else None,
        }


@dataclass(frozen=True)
class Deployments:
    """``[deployments]`` of a ``kind = "deployments"`` study: ``count`` random layouts of K UEs
    and W IRSs in the area [0, area_m[0]] x [0, area_m[1]] (pipeline/study/deployments.py draws
    deployment i from ``numpy.random.default_rng([seed, i])``)."""

    count: int = 20  # deployments [-]
    seed: int = 1  # [-]
    K: int = 3  # UEs per deployment [-]
    W: int = 4  # IRSs per deployment [-]
    area_m: tuple = (100.0, 100.0)  # [m] width (x) and depth (y) of the area, from the origin
    placement: str = (
        "near_ue"  # "near_ue": each IRS within near_ue_radius_m of a random UE; "uniform"
    )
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
    #: ``[reliability]``: every case a search for the margins that meet Q with probability
    #: target (pipeline/study/reliability.py); None: the cases as they are
    reliability: Reliability | None = None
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
            chosen = tuple(zip((k for k, _ in self.axes), combo, strict=True))
            sc = {k.split(".", 1)[1]: v for k, v in chosen if k.startswith("scenario.")}
            opt = {k.split(".", 1)[1]: v for k, v in chosen if k.startswith("solver.")}
            points.append(
                (
                    chosen,
                    dataclasses.replace(self.scenario, **sc),
                    dataclasses.replace(self.solver, **opt),
                )
            )
        return points


#: the models of [verify] los and blockage (pipeline.model.delivery.LOS_MODELS, BLOCKAGE_MODELS,
#: kept equal by a test; the study checks stay import-light)
VERIFY_MODELS = {"los": ("fixed", "geometric"), "blockage": ("independent", "static")}


#: solver keys that only the "converged" discretization reads (solvers/refine.py); with the
#: paper's discretization they do not determine a result (nor a case id, pipeline/study/cases.py)
REFINEMENT_KEYS = ("discretization", "N_max")
