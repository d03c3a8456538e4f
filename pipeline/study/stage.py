"""The contract between solver stages and their observers (docs/design.md section 3).

A stage is a generator: it yields one :class:`Iterate` per SCA iteration (iteration 0 is the
initial point) and finally one :class:`Result`.  Observers (MCAP archive, Rerun live view)
consume these records; they never call back into the solver.  This module imports nothing
but numpy so that every layer can share it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol, Union

import numpy as np


@dataclass(frozen=True)
class Iterate:
    """State of one SCA iteration (channel ``/sca/iterate``).

    Shapes: ``q_m`` [(N+1) x 2] [m], ``T_s`` [N] [s], ``tau_s`` [N x K] [s], ``eta_s``
    [N x W x K] [s] or None (only the matching technique has eta), ``A`` the rate slack of
    (P2)/(P5) [sqrt(Mbit)], same shape as the data-carrying time variable.
    """

    iteration: int
    q_m: np.ndarray
    T_s: np.ndarray
    tau_s: np.ndarray
    eta_s: np.ndarray | None
    A: np.ndarray | None
    objective_j: float  # value of the convex subproblem [J] (NaN at iteration 0)
    energy_j: float  # E_tot of (q, T, tau) recomputed with P(V) [J]
    solver_status: str
    solve_time_s: float
    build_time_s: float
    #: how many times the path was refined before this iterate (0: the initial N; the
    #: "converged" discretization, solvers/refine.py)
    refinement: int = 0
    #: segments of the problem's discretization merged into one segment of this iterate:
    #: > 1 in the coarse phase of coarse-to-fine in N (solvers/coarse.py), whose iterates
    #: are not plans of the problem: coarse segment n, merging s_n <= coarsening segments,
    #: is verified against s_n Delta_max [-]
    coarsening: int = 1
    #: interior-point iterations of this iterate's subproblem solve, recovery solves
    #: included (0: no conic solve, e.g. the initial point) [-]
    ipm_iterations: int = 0
    #: how a subproblem the conic solver did not solve at once was recovered
    #: (solvers/problems.ConicSolver; "": solved at once)
    recovery: str = ""
    #: the transmit-point weights g_k of eq. (76) of this iterate [K] [-]
    #: (``low_complexity_speed``'s search; None for every other stage)
    g: np.ndarray | None = None

    @property
    def N(self) -> int:
        """Number of path segments of this iterate [-]."""
        return int(np.asarray(self.T_s).shape[0])


@dataclass(frozen=True)
class Result:
    """Final outcome of a stage (channel ``/run/result``), judged on the ORIGINAL problem."""

    technique: str
    Q_mbit: np.ndarray  # [K] data constraint per UE [Mbit]
    energy_j: float  # E_tot [J]
    q_m: np.ndarray
    T_s: np.ndarray
    tau_s: np.ndarray
    eta_s: np.ndarray | None
    data_mbit: np.ndarray  # [K] delivered, closed-form rate at q[n] [Mbit]
    feasible: bool
    converged: bool
    iterations: int
    status: str
    wall_time_s: float
    residuals: dict = field(default_factory=dict)  # name -> worst violation (<= 0 is OK)
    refinements: int = 0  # path refinements of the "converged" discretization [-]
    #: the "converged" discretization's verdict: True when the path budget N Delta_max was
    #: slack and E_tot settled, False when the N limit stopped it, None when not judged (the
    #: paper's discretization, Algorithm 2, or an SCA that did not converge)
    discretization_converged: bool | None = None


Record = Union[Iterate, Result]


class Stage(Protocol):
    """A technique's stage (:mod:`pipeline.study.techniques`): yields Iterates, then one Result.
    ``start``: a plan (q [m], T [s], tau [s], eta [s] or None) to start an SCA from (a step of
    a reliability search, pipeline/study/reliability.py); the runner passes it only to the
    cases that have one, so a stage without the argument runs every other case."""

    def __call__(self, technique: str, sc, Q_mbit, options, start=None) -> Iterator[Record]: ...


class Observer(Protocol):
    """A sink of one case: the archive writer, the Rerun view, the progress bar.  Told that
    the case is computed (``on_start``), receives its records in order, then
    ``close(completed)`` once: ``completed`` is False when the case failed or was interrupted
    (the archive then stays ``.partial``)."""

    def on_start(self) -> None: ...

    def on_iterate(self, it: Iterate) -> None: ...

    def on_result(self, res: Result) -> None: ...

    def close(self, completed: bool) -> None: ...
