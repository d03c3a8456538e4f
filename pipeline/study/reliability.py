"""The target-reliability search of ``[reliability]`` (docs/design.md section 12): the
per-UE margins chi_k (Sec. III-B: the data constraint becomes Q + chi_k) with which a plan
delivers Q to every UE with probability ``target`` under instantaneous channels.

A searched case is a sequence of ordinary cases, each one plan and its verification:

1. step 0 is the study's own case (its ``solver.chi_mbit``, its start), so its archive is
   the same as the one without ``[reliability]`` (fig7's cases for ``fig7_reliable``);
2. each step's plan is flown ``flights`` times (:mod:`pipeline.model.delivery`, the
   search's ``seed``, the same flights at every step: common random numbers, so that the
   delivered data change with chi smoothly and not by resampling noise);
3. if every UE's P(Q met) is at least the stopping level ``target + STOP_Z se`` (se the
   binomial standard error at ``target`` and ``flights``), and no UE's positive margin is
   loose (P(Q met) above ``target + LOOSE_Z se`` while the margins cost energy), the search
   stops; else each UE's margin moves so that its (1 - aim) quantile of the delivered
   data, aim = ``target + AIM_Z se``, reaches Q (:func:`next_chi`), and the next step
   re-plans from the last plan (its SCA starts there: the case id holds the start's id);
   lowering loose margins ends after ``REFINE_PATIENCE`` steps without a cheaper plan that
   meets the stopping level; ``max_steps`` steps, or margins an earlier step had, end it
   too;
4. the search's plan is the cheapest step that met the stopping level; it is flown again
   on fresh flights (``check_seed``), and the search is ``reliable`` when every UE has
   P(Q met) >= target there.

The fresh check asks the point estimate of every UE to reach the target, so the search aims
above it: a UE that stops at the stopping level (two standard errors above the target) and
whose true probability is there fails the fresh check with probability ~0.02 (one-sided
normal; the estimate on the search's flights is also tuned to them, which the fresh flights
are not), one at the aim (three standard errors) with ~0.001; a stopping level one standard
error below the aim keeps the search from chasing Monte Carlo noise around it.  At
target = 0.95 and 2,000 flights: se = 0.0049, aim 0.9646, stopping level 0.9597.  The
energy a search reports is thus that of P(Q met) ~0.96-0.965 on its flights, an upper
bound on the energy of exactly 0.95.

The search is a generator (:func:`search`): it yields what it needs, :class:`Plan` (a case to
compute or read) and :class:`Verify` (a verification), and is sent the answer (a
:class:`Planned`, a verification message, or None where it is not there).  The runner
(pipeline/run/reliability.py) answers by computing; the report answers from archives only,
so both follow the one search and reach the same cases by their ids.  Numpy only: no
solver, no file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Generator

import numpy as np

from pipeline.model.rate import PAIRED
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case, sca_case

#: the search aims each UE at P(Q met) = target + AIM_Z se [-]
AIM_Z = 3.0
#: and stops when every UE is at target + STOP_Z se or above [-]
STOP_Z = 2.0
#: a UE with a positive margin above target + LOOSE_Z se has more margin than it needs [-]
LOOSE_Z = 5.0
#: margins that raise E_tot by less than this fraction over step 0 cost nothing: a loose
#: one is not refined [-] (the straight-line region, where the data constraint is slack)
FREE_RTOL = 1e-3
#: lowering loose margins stops after this many steps without a cheaper plan that meets
#: the stopping level [-] (the data of coupled UEs, or Algorithm 2's plans, need not
#: follow one margin smoothly)
REFINE_PATIENCE = 2
#: one step raises a UE's planned data at most this factor [-] (a quantile near 0)
GROWTH_MAX = 4.0
#: a margin is at most this many times Q [-]: a UE that a plan for 10 Q does not serve
#: reliably is not served by more of the same (the search then stalls, saying so)
CHI_MAX_FACTOR = 9.0
#: flights below the aimed quantile at least (an order statistic, not the minimum) [-]
TAIL_FLIGHTS_MIN = 5
#: margins are rounded to this many decimals [Mbit] (1e-4 Mbit = 100 bit, far below any
#: margin that matters): a step's case id then holds the same margins on every machine,
#: unless a value falls on a rounding boundary, so `diff` finds the same steps
CHI_DIGITS = 4
#: Wilson score interval: two-sided 95 % [-]
WILSON_Z = 1.959963984540054


def standard_error(target: float, flights: int) -> float:
    """Binomial standard error of P(Q met) at ``target`` over ``flights`` flights [-]."""
    return math.sqrt(target * (1.0 - target) / flights)


def aim_level(target: float, flights: int) -> float:
    """The P(Q met) the search aims each UE at [-]."""
    return target + AIM_Z * standard_error(target, flights)


def loose_level(target: float, flights: int) -> float:
    """The P(Q met) above which a UE's (positive) margin is loose: the search goes on to
    lower it when the margins cost energy [-]."""
    return target + LOOSE_Z * standard_error(target, flights)


def stop_level(target: float, flights: int) -> float:
    """The P(Q met) at which every UE must be for the search to stop [-]."""
    return target + STOP_Z * standard_error(target, flights)


def wilson(p: np.ndarray, flights: int, z: float = WILSON_Z) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of binomial proportions ``p`` over ``flights`` trials: (lower,
    upper) [-] (Wilson 1927; the normal interval fails near 0 and 1)."""
    p = np.asarray(p, float)
    n = float(flights)
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


# ------------------------------------------------------------------------ the protocol


@dataclass(frozen=True)
class Plan:
    """Request: the plan of ``case`` (computed, or read from its archive)."""

    case: Case


@dataclass(frozen=True)
class Verify:
    """Request: the verification of ``case`` with ``settings``; ``role`` "search" (the
    search's flights) or "check" (the final check's fresh flights)."""

    case: Case
    settings: dict
    role: str


@dataclass(frozen=True)
class Planned:
    """Answer to :class:`Plan`: the case's outcome (:mod:`pipeline.study.outcomes`), its
    text, and its Result (None when it failed: no result)."""

    outcome: str
    message: str
    result: Any = None


@dataclass(frozen=True)
class Step:
    """One plan-verify step: the margins it was planned with [K] [Mbit], its case's
    outcome, E_tot [J], and on the search's flights P(Q met) [K] [-] and the (1 - aim)
    quantile of the delivered data [K] [Mbit] (None when it has no verification)."""

    index: int
    case: Case
    chi_mbit: tuple
    outcome: str
    message: str
    energy_j: float | None = None
    p_met: np.ndarray | None = None
    tail_mbit: np.ndarray | None = None
    planned_mbit: np.ndarray | None = None


@dataclass(frozen=True)
class Check:
    """The final plan on fresh flights: P(Q met) per UE [-] with its Wilson 95 % interval."""

    case: Case
    flights: int
    p_met: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    mean_mbit: np.ndarray


@dataclass(frozen=True)
class Search:
    """A finished (or, read from archives, incomplete) search of one case: its steps, how it
    ended (:data:`pipeline.study.outcomes.SEARCH_OUTCOMES`) and why, and its final check."""

    base: Case
    target: float
    steps: tuple
    outcome: str
    detail: str
    check: Check | None = None
    #: the step whose plan is the search's: the cheapest that met the stopping level (None:
    #: none did)
    chosen: int | None = None
    #: what ended the steps: "met" (the stopping rule), "refined" (lowering loose margins
    #: found no cheaper plan in REFINE_PATIENCE steps), "max_steps", "stalled" (the next
    #: margins were an earlier step's), "" (a failed plan, or not there)
    ended_by: str = ""

    @property
    def final(self) -> Step | None:
        """The search's plan: the chosen step, else the last verified one."""
        if self.chosen is not None:
            return self.steps[self.chosen]
        done = [s for s in self.steps if s.p_met is not None]
        return done[-1] if done else None

    @property
    def ok(self) -> bool:
        return self.outcome == _outcomes.RELIABLE

    def text(self) -> str:
        return f"{_outcomes.SEARCH_TEXT[self.outcome]}: {self.detail}"


# ------------------------------------------------------------------------ the search


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.atleast_1d(v)) + "]"


def step_case(base: Case, index: int, chi: tuple, previous: Case, plan) -> Case:
    """Step ``index`` of the search of ``base``: its case with margins ``chi`` [K] [Mbit],
    its SCA started from ``plan`` (the Result of step ``previous``; its id is in the new
    case's id).  Algorithm 2 and its variant (no SCA) plan from scratch."""
    solver = dataclasses.replace(base.solver, chi_mbit=tuple(float(c) for c in chi))
    warm = base.technique not in PAIRED
    return sca_case(
        base.study,
        base.technique,
        base.Q_mbit,
        base.scenario,
        solver,
        base.axes,
        base.deployment,
        step=index,
        start=previous.case_id if warm else None,
        start_plan=(
            (
                np.asarray(plan.q_m),
                np.asarray(plan.T_s),
                np.asarray(plan.tau_s),
                None if plan.eta_s is None else np.asarray(plan.eta_s),
            )
            if warm
            else None
        ),
    )


def next_chi(steps: list[Step], Q: float, stop: float, over: float, lower: bool) -> tuple:
    """The margins of the next step [K] [Mbit] from the verified steps so far.  Only the
    UEs that need it move: one below the stopping level ``stop`` is raised; one whose
    positive margin is loose (P(Q met) above ``over``) is lowered when ``lower`` (the margins
    cost energy); every other UE keeps its margin (moving it would shift the others' data
    through the shared trajectory for nothing).  A UE that moves, with x(chi) its (1 - aim)
    quantile of the delivered data at the step's margins:

    * where two steps bracket Q (x < Q at one, x >= Q at a larger chi), the secant
      between the nearest such pair (regula falsi: it keeps the bracket);
    * else scaled from the last step: its planned data P = max(Q + chi_k, the plan's
      closed-form data of UE k) times Q / x (the delivered data scale with the time a UE
      is served), at most :data:`GROWTH_MAX` times P.

    A margin is never below 0 (a negative margin plans below Q) nor above
    :data:`CHI_MAX_FACTOR` Q, and it is rounded to :data:`CHI_DIGITS` decimals."""
    last = steps[-1]
    assert last.tail_mbit is not None and last.planned_mbit is not None
    assert last.p_met is not None
    K = len(last.chi_mbit)
    new = []
    for k in range(K):
        p, c = float(last.p_met[k]), float(last.chi_mbit[k])
        if not (p < stop or (lower and c > 0.0 and p > over)):
            new.append(c)
            continue
        hist = [(s.chi_mbit[k], float(s.tail_mbit[k])) for s in steps if s.tail_mbit is not None]
        lo = [h for h in hist if h[1] < Q]
        hi = [h for h in hist if h[1] >= Q]
        c_lo = max(lo) if lo else None
        c_hi = min(hi) if hi else None
        if c_lo is not None and c_hi is not None and c_lo[0] < c_hi[0] and c_hi[1] > c_lo[1]:
            chi = c_lo[0] + (Q - c_lo[1]) * (c_hi[0] - c_lo[0]) / (c_hi[1] - c_lo[1])
        else:
            P = max(Q + c, float(last.planned_mbit[k]))
            x = float(last.tail_mbit[k])
            grown = GROWTH_MAX * P if x <= 0 else min(P * Q / x, GROWTH_MAX * P)
            chi = grown - Q
        chi = min(chi, CHI_MAX_FACTOR * Q)
        new.append(round(max(float(chi), 0.0), CHI_DIGITS) + 0.0)  # + 0.0: never -0.0
    return tuple(new)


def search(base: Case, rel) -> Generator[Plan | Verify, Any, Search]:
    """The search of ``base`` (a case of the study; ``rel`` its
    :class:`pipeline.study.schema.Reliability`): yields :class:`Plan` and :class:`Verify`
    requests, is sent their answers (None: not there, the search ends ``incomplete``), and
    returns the :class:`Search` (module docstring)."""
    K = base.scenario.K
    Q = float(base.Q_mbit)
    F = rel.flights
    aim, stop = aim_level(rel.target, F), stop_level(rel.target, F)
    over = loose_level(rel.target, F)
    chi = base.solver.chi_per_ue(K)
    case = base
    steps: list[Step] = []
    chosen: int | None = None
    ended_by, stalled_at = "", 0

    def ended(outcome, detail, check=None):
        return Search(base, rel.target, tuple(steps), outcome, detail, check, chosen, ended_by)

    def met(x: Step) -> bool:
        return x.p_met is not None and bool(np.all(x.p_met >= stop))

    def costs(x: Step) -> bool:
        """The margins cost energy: the plan is dearer than step 0's by FREE_RTOL."""
        e0 = steps[0].energy_j
        return e0 is not None and float(x.energy_j or 0.0) > float(e0) * (1.0 + FREE_RTOL)

    def loose(x: Step) -> bool:
        """Some UE's margin is far more than it needs (P(Q met) above the loose level),
        and the margins cost energy."""
        assert x.p_met is not None
        return costs(x) and any(
            c > 0.0 and pk > over for c, pk in zip(x.chi_mbit, x.p_met, strict=True)
        )

    while True:
        got = yield Plan(case)
        if got is None:
            return ended(_outcomes.INCOMPLETE, f"step {len(steps)} has no archive")
        if got.outcome != _outcomes.CONVERGED:
            steps.append(Step(len(steps), case, chi, got.outcome, got.message))
            return ended(
                _outcomes.PLAN_FAILED,
                f"step {len(steps) - 1} (chi = {_fmt(chi)} Mbit): {got.message}",
            )
        v = yield Verify(case, rel.settings("search"), "search")
        if v is None:
            steps.append(
                Step(len(steps), case, chi, got.outcome, got.message, float(got.result.energy_j))
            )
            return ended(_outcomes.INCOMPLETE, f"step {len(steps) - 1} has no verification")
        p = np.asarray(v["p_met"], float)
        tail = np.quantile(np.asarray(v["delivered_mbit"], float), 1.0 - aim, axis=0)
        steps.append(
            Step(
                len(steps),
                case,
                chi,
                got.outcome,
                got.message,
                float(got.result.energy_j),
                p,
                tail,
                np.asarray(v["planned_mbit"], float),
            )
        )
        last = steps[-1]
        if met(last) and not loose(last):
            ended_by = "met"
            break
        good = [x for x in steps if met(x)]
        if good:  # lowering loose margins: give up when it no longer finds a cheaper plan
            best = min(good, key=lambda x: float(x.energy_j or np.inf)).index
            if last.index - best >= REFINE_PATIENCE:
                ended_by = "refined"
                break
        if len(steps) >= rel.max_steps:
            ended_by = "max_steps"
            break
        new = next_chi(steps, Q, stop, over, costs(last))
        again = [x.index for x in steps if x.chi_mbit == new]
        if again:  # the same margins again: the same plan and flights (a cycle)
            ended_by = "stalled"
            stalled_at = again[0]
            break
        case = step_case(base, len(steps), new, case, got.result)
        chi = new
    good = [x for x in steps if met(x)]
    if good:  # the cheapest plan that met the stopping level is the search's
        chosen = min(good, key=lambda x: float(x.energy_j or np.inf)).index
        pick = steps[chosen]
        outcome = None
        detail = (
            f"P(Q met) {_fmt(pick.p_met)} >= {stop:.4g} on the search's flights at step "
            f"{chosen}"
            + (f" (the cheapest of {len(good)} that met it)" if len(good) > 1 else "")
            + (
                "; reliability.max_steps ended the search while a margin was loose"
                if ended_by == "max_steps"
                else f"; lowering the loose margins found no cheaper plan in {REFINE_PATIENCE} "
                "steps"
                if ended_by == "refined"
                else f"; the next margins were those of step {stalled_at} again"
                if ended_by == "stalled"
                else ""
            )
        )
    else:
        chosen = None
        pick = steps[-1]
        assert pick.p_met is not None
        p = pick.p_met
        low = ", ".join(str(k + 1) for k in np.flatnonzero(p < stop))
        if ended_by == "stalled":
            outcome = _outcomes.STALLED
            detail = (
                f"step {len(steps)} would plan with the margins of step {stalled_at} again; "
                f"P(Q met) {_fmt(p)}, below {stop:.4g} for UE {low}"
            )
        else:
            outcome = _outcomes.NOT_REACHED
            detail = (
                f"after {len(steps)} step(s) P(Q met) {_fmt(p)}, below {stop:.4g} for UE "
                f"{low} (reliability.max_steps)"
            )
    case = pick.case
    c = yield Verify(case, rel.settings("check"), "check")
    if c is None:
        return ended(_outcomes.INCOMPLETE, "the final check's verification is not there")
    pc = np.asarray(c["p_met"], float)
    lo, hi = wilson(pc, F)
    check = Check(case, F, pc, lo, hi, np.asarray(c["mean_mbit"], float))
    if outcome is None:
        fresh_ok = bool(np.all(pc >= rel.target))
        outcome = _outcomes.RELIABLE if fresh_ok else _outcomes.UNCONFIRMED
        detail += f"; fresh flights: P(Q met) {_fmt(pc)}" + (
            ""
            if fresh_ok
            else f", below {rel.target:g} for UE "
            + ", ".join(str(k + 1) for k in np.flatnonzero(pc < rel.target))
        )
    else:
        detail += f"; fresh flights: P(Q met) {_fmt(pc)}"
    return ended(outcome, detail, check)
