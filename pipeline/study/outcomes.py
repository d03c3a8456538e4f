"""What happened to a case: the one outcome vocabulary of every stage and sink.

Every case ends in exactly one outcome, judged from its :class:`pipeline.study.stage.Result` (so an
archive written by older code gets the same judgement as a fresh one) or from the exception
that ended it:

=================  ===================  =====================================================
machine name       human text           meaning
=================  ===================  =====================================================
``converged``      converged            the SCA stopped because E_tot fell by less than
                                        epsilon (Algorithm 1), or a closed form (Algorithm 2)
                                        gave the result; the result meets every constraint of
                                        the original problem (P1)/(P4)/(P6)
``not_discretiza-  not discretization-  (``solver.discretization = "converged"`` only) the
tion_converged``   converged            SCA converged at every N it tried, but the N limit
                                        ``solver.N_max`` stopped the refinement while the
                                        path still used its budget N Delta_max or E_tot still
                                        changed by 0.1 % or more (solvers/refine.py); the
                                        result meets every constraint of the original problem
``not_converged``  not converged        the iteration limit ``max_iterations`` was reached
                                        with E_tot still falling by more than epsilon
``solver_stopped`` solver stopped       the conic solver (Clarabel) returned a status other
                                        than Solved/AlmostSolved, e.g. InsufficientProgress,
                                        MaxIterations, NumericalError, or a solved iterate
                                        failed verification; the result is the last verified
                                        iterate ``l`` ("at iteration l")
``infeasible``     infeasible           the result misses a constraint of the ORIGINAL
                                        problem: the residuals name which and by how much.
                                        Wins over every other outcome except ``failed``
``failed``         failed               an exception ended the case; there is no result
=================  ===================  =====================================================

Only ``converged`` is a good outcome: a sweep exits 0 only when every case converged.  How a
result was obtained is orthogonal: ``computed`` now, ``archived`` (read from this study's
archive), ``linked`` (from another study's) or ``busy`` (in another run); a reused archive
reports the outcome stored in it.
A rate curve (Fig. 2: closed form and Monte Carlo, no iterations) that finished is
``converged``.

This module is at the bottom of the layers (stdlib only): solvers, runner, sweep, progress,
live view and report all import it, none of them is imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

CONVERGED = "converged"
NOT_DISCRETIZATION_CONVERGED = "not_discretization_converged"
NOT_CONVERGED = "not_converged"
SOLVER_STOPPED = "solver_stopped"
INFEASIBLE = "infeasible"
FAILED = "failed"

#: every outcome, best first
OUTCOMES = (
    CONVERGED,
    NOT_DISCRETIZATION_CONVERGED,
    NOT_CONVERGED,
    SOLVER_STOPPED,
    INFEASIBLE,
    FAILED,
)
TEXT = {
    CONVERGED: "converged",
    NOT_DISCRETIZATION_CONVERGED: "not discretization-converged",
    NOT_CONVERGED: "not converged",
    SOLVER_STOPPED: "solver stopped",
    INFEASIBLE: "infeasible",
    FAILED: "failed",
}

#: how a case's result was obtained: computed by this run, its finished archive found in this
#: study's folder, hard-linked (or copied) from another study's folder; ``busy``: another
#: process is computing it and this run did not wait (no outcome yet)
COMPUTED, ARCHIVED, LINKED, BUSY = "computed", "archived", "linked", "busy"

#: conic solver (Clarabel) statuses whose solution the SCA accepts and iterates on
SOLVED_STATUSES = ("Solved", "AlmostSolved")
#: status of the iterate that no conic solver produced: the initial point of Algorithm 1
INITIAL = "initial"
#: status of the closed form of Algorithm 2 (its one iterate and its result)
CLOSED_FORM = "closed_form"
#: status of the transmit-point search of ``low_complexity_speed`` (its iterates and its
#: result: fixed-path solves, no conic solver; solvers/lowcomplexity_speed.py)
SEARCHED = "searched"
#: status of a ``low_complexity_speed`` result whose fixed-path dual bound does not certify
#: it within its tolerance (solvers/lowcomplexity_speed.GAP_ACCEPT): ``solver_stopped``
UNCERTIFIED = "uncertified"
#: status of the iterate that starts a refinement: the converged path resampled to 1.5 N
#: segments (solvers/refine.py), before the SCA goes on from it
REFINED = "refined"
#: status of the iterate that ends the coarse phase of coarse-to-fine in N: the coarse
#: result resampled to the problem's N (solvers/coarse.py), before the SCA goes on from it
RESAMPLED = "resampled"
#: status of an iterate that extrapolates the two SCA iterates before it
#: (solvers/extrapolate.py), made feasible and verified; the next subproblem is linearized there
EXTRAPOLATED = "extrapolated"
#: statuses of iterates that no conic solver produced
NO_SOLVER_STATUSES = (INITIAL, CLOSED_FORM, SEARCHED, REFINED, RESAMPLED, EXTRAPOLATED)

#: the constraint of the original problem behind each residual of
#: :func:`pipeline.solvers.feasibility.verify` (unit from the name's suffix)
CONSTRAINTS = {
    "start_m": "start q[1] = q_0",
    "end_m": "end q[N+1] = q_F",
    "Delta_max_m": "segment length Delta_n <= Delta_max",
    "V_max_m": "speed Delta_n <= V_max T_n",
    "T_nonneg_s": "T_n >= 0",
    "tau_nonneg_s": "tau_nk >= 0",
    "tdma_s": "TDMA sum_k tau_nk <= T_n",
    "eta_nonneg_s": "eta_nwk >= 0",
    "matching_s": "IRS matching sum_w eta_nwk <= tau_nk",
    "data_mbit": "data delivered >= Q_k",
    "no_fly_m": "trajectory outside every no-fly zone (solver.no_fly)",
}
_UNITS = (("_mbit", "Mbit"), ("_m", "m"), ("_s", "s"))

#: Rerun text-log levels
INFO, WARN, ERROR = "INFO", "WARN", "ERROR"
_LEVEL = {
    CONVERGED: INFO,
    NOT_DISCRETIZATION_CONVERGED: WARN,
    NOT_CONVERGED: WARN,
    SOLVER_STOPPED: ERROR,
    INFEASIBLE: ERROR,
    FAILED: ERROR,
}


def _unit(name: str) -> str:
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def violations(residuals: dict | None) -> dict:
    """The constraints a result misses: residual name -> violation beyond tolerance (> 0, or
    NaN/inf where a residual is not finite), in the order of ``residuals``."""
    out = {}
    for k, v in (residuals or {}).items():
        v = float(v)
        if not (math.isfinite(v) and v <= 0.0):
            out[str(k)] = v
    return out


def describe_violation(name: str, amount: float) -> str:
    """One constraint a result misses, in words, e.g. ``data delivered >= Q_k (data_mbit)
    missed by 3.2 Mbit``."""
    what = CONSTRAINTS.get(name, name)
    tag = f" ({name})" if name in CONSTRAINTS else ""
    if not math.isfinite(amount):
        return f"{what}{tag} not evaluable ({amount})"
    unit = _unit(name)
    return f"{what}{tag} missed by {amount:.3g}{' ' + unit if unit else ''}"


@dataclass(frozen=True)
class Verdict:
    """The outcome of one case and what it rests on.

    ``outcome``: one of :data:`OUTCOMES`; ``solver_status``: the status the stage recorded
    (Clarabel's, ``closed_form``, or the exception for ``failed``); ``iterations``: the
    iterate the result is (None if failed before any); ``violations``: constraint ->
    amount missed (units of :data:`CONSTRAINTS` names), only for ``infeasible``;
    ``stopped_by``: for an infeasible result, the outcome its iterations alone would have had.
    """

    outcome: str
    solver_status: str = ""
    iterations: int | None = None
    violations: dict = field(default_factory=dict)
    stopped_by: str = ""
    N: int | None = None  # path segments of the result [-] (for the refinement's detail)
    refinements: int = 0  # path refinements of the "converged" discretization [-]

    @property
    def ok(self) -> bool:
        """Only a converged, feasible result is good."""
        return self.outcome == CONVERGED

    @property
    def text(self) -> str:
        """Human text of the outcome alone, e.g. ``solver stopped``."""
        return TEXT[self.outcome]

    def _how(self, outcome: str) -> str:
        at = f" at iteration {self.iterations}" if self.iterations is not None else ""
        refined = (
            f" after {self.refinements} refinement{'s' if self.refinements != 1 else ''}"
            f" (N = {self.N})"
            if self.refinements
            else ""
        )
        if outcome == CONVERGED:
            if self.solver_status == CLOSED_FORM:
                return "converged (closed form)"
            if self.solver_status == SEARCHED:
                n = self.iterations
                if not n:
                    return "converged (transmit-point search: no move beyond its start)"
                return f"converged (transmit-point search, {n} move{'' if n == 1 else 's'})"
            return f"converged{at}{refined}"
        if outcome == NOT_DISCRETIZATION_CONVERGED:
            return (
                f"not discretization-converged: the N limit solver.N_max stopped the "
                f"refinement at N = {self.N} with the path budget N Delta_max still used "
                f"or E_tot still changing; SCA converged{at}"
            )
        if outcome == NOT_CONVERGED:
            if self.solver_status == SEARCHED:
                n = self.iterations
                return (
                    f"not converged: the transmit-point search reached its bound of "
                    f"fixed-path solves after {n} move{'' if n == 1 else 's'}"
                )
            return f"not converged: iteration limit reached{at}"
        if outcome == SOLVER_STOPPED:
            if self.solver_status == UNCERTIFIED:
                return (
                    "solver stopped (uncertified): the fixed-path dual bound does not "
                    "certify the plan within its tolerance"
                )
            return f"solver stopped ({self.solver_status}){at}"
        return TEXT[outcome]

    def detail(self) -> str:
        """One line: the outcome and why, e.g. ``solver stopped (InsufficientProgress) at
        iteration 0`` or ``infeasible: data delivered >= Q_k (data_mbit) missed by 3.2 Mbit;
        converged at iteration 5``."""
        if self.outcome == FAILED:
            return f"failed: {self.solver_status}" if self.solver_status else "failed"
        if self.outcome == INFEASIBLE:
            missed = "; ".join(describe_violation(k, v) for k, v in self.violations.items())
            how = f"; {self._how(self.stopped_by)}" if self.stopped_by else ""
            return f"infeasible: {missed or 'not feasible'}{how}"
        return self._how(self.outcome)

    @property
    def level(self) -> str:
        """Log level of the final result in the live view: converged INFO, not converged
        WARN, anything else ERROR."""
        return _LEVEL[self.outcome]

    def to_dict(self) -> dict:
        """JSON-ready record (run.json)."""
        return {
            "outcome": self.outcome,
            "outcome_text": self.text,
            "detail": self.detail(),
            "solver_status": self.solver_status,
            "iterations": self.iterations,
            "violations": dict(self.violations),
        }


def judge(
    feasible: bool,
    converged: bool,
    status: str,
    iterations: int,
    residuals: dict | None = None,
    discretization_converged: bool | None = None,
    N: int | None = None,
    refinements: int = 0,
) -> Verdict:
    """The outcome of a stage's result from its archived fields (``/run/result``).

    Algorithm 1 leaves its loop in one of three ways: E_tot fell by less than epsilon
    (``converged``); a subproblem came back with a status outside :data:`SOLVED_STATUSES`
    or a solved iterate failed verification (``status`` holds that status; the result is
    the last verified iterate); or the iteration limit was reached (``converged`` false and
    ``status`` the last subproblem's Solved/AlmostSolved).  Then feasibility on the original
    problem overrides all of these.  A converged SCA whose "converged" discretization hit its
    N limit (``discretization_converged`` False) is ``not_discretization_converged``.
    """
    status = str(status)
    if converged and discretization_converged is False:
        how = NOT_DISCRETIZATION_CONVERGED
    elif converged:
        how = CONVERGED
    elif status in SOLVED_STATUSES or status in NO_SOLVER_STATUSES:
        how = NOT_CONVERGED
    else:
        how = SOLVER_STOPPED
    its = int(iterations)
    if not feasible:
        missed = violations(residuals)
        return Verdict(
            INFEASIBLE, status, its, missed, stopped_by=how, N=N, refinements=refinements
        )
    return Verdict(how, status, its, N=N, refinements=refinements)


def judge_result(res) -> Verdict:
    """:func:`judge` of a :class:`pipeline.study.stage.Result`."""
    T = getattr(res, "T_s", None)
    return judge(
        res.feasible,
        res.converged,
        res.status,
        res.iterations,
        res.residuals,
        getattr(res, "discretization_converged", None),
        None if T is None else len(T),
        getattr(res, "refinements", 0),
    )


def failure(message: str, iterations: int | None = None) -> Verdict:
    """The outcome of a case that an exception ended (``message``: the exception, one line)."""
    return Verdict(FAILED, str(message), iterations)


def finished() -> Verdict:
    """The outcome of a finished case without an iterative result (the Fig. 2 rate curve)."""
    return Verdict(CONVERGED)


def iterate_level(solver_status: str) -> str:
    """Live-view log level of one iterate: INFO for an accepted subproblem status or an
    iterate no solver made (initial point, closed form), WARN otherwise (the SCA stops)."""
    s = str(solver_status)
    return INFO if s in SOLVED_STATUSES or s in NO_SOLVER_STATUSES else WARN


def counts(outcomes, vocabulary: tuple = OUTCOMES) -> dict:
    """Number of cases per outcome (every outcome present, in :data:`OUTCOMES` order; of
    searches with ``vocabulary`` :data:`SEARCH_OUTCOMES`)."""
    c = {o: 0 for o in vocabulary}
    for o in outcomes:
        if o in c:
            c[o] += 1
    return c


# ------------------------------------------------------------------ reliability searches

#: How a reliability search ended (pipeline/study/reliability.py), one per searched case;
#: only ``reliable`` keeps a run's exit code 0:
#:
#: * ``reliable``: every UE met the stopping level on the search's flights, and then
#:   P(Q met) >= target on the final check's fresh flights;
#: * ``unconfirmed``: the search's flights met the stopping level, the fresh flights did
#:   not (some UE below target there);
#: * ``not_reached``: ``max_steps`` plan-verify steps without meeting the stopping level;
#: * ``stalled``: the next margins are an earlier step's (a cycle), without meeting the
#:   stopping level;
#: * ``plan_failed``: a step's plan did not converge (its case outcome says how);
#: * ``incomplete``: a step's archive or verification is not there (the report's view of
#:   a search not run to its end; the run's when a step is busy in another run, cannot be
#:   read or cannot be verified).
RELIABLE = "reliable"
UNCONFIRMED = "unconfirmed"
NOT_REACHED = "not_reached"
STALLED = "stalled"
PLAN_FAILED = "plan_failed"
INCOMPLETE = "incomplete"
SEARCH_OUTCOMES = (RELIABLE, UNCONFIRMED, NOT_REACHED, STALLED, PLAN_FAILED, INCOMPLETE)
SEARCH_TEXT = {
    RELIABLE: "reliable",
    UNCONFIRMED: "not confirmed on fresh flights",
    NOT_REACHED: "target not reached",
    STALLED: "stalled",
    PLAN_FAILED: "plan failed",
    INCOMPLETE: "incomplete",
}
