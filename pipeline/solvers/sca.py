"""The SCA loop of Algorithm 1 for (P5) general, (P7) matching and the no-IRS benchmark.

``solve`` is a generator: it yields one Iterate per iteration (iteration 0 is the initial
point) and then one Result.  It knows nothing of files, MCAP or Rerun.  SISU (P3) and SIMU
(P4) are the special cases K = 1 and/or W = 1 of the same code.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from pipeline.model.channel import distances, link_gains
from pipeline.model.power import segment_lengths, trajectory_energy
from pipeline.model.rate import segment_rates
from pipeline.solvers import coarse, extrapolate, problems, refine
from pipeline.solvers.feasibility import verify
from pipeline.solvers.initial import (
    Point,
    initial_point,
    warm_start,
    with_data,
    with_feasible_times,
)
from pipeline.study.outcomes import EXTRAPOLATED, INITIAL, REFINED, RESAMPLED, SOLVED_STATUSES
from pipeline.study.stage import Iterate, Record, Result


@dataclass
class _State:
    point: Point
    lin: problems.Linearization
    energy_j: float


def _y_equality(T, D, v_0):
    """The value of y_n at which T^4/y^2 = y^2 + D^2/v_0^2 (eq. (35)) holds with equality [s]:
    y = T (sqrt(1 + V^4/(4 v_0^4)) - V^2/(2 v_0^2))^{1/2}, V = D/T (Zeng, Xu & Zhang 2019)."""
    V = np.divide(D, T, out=np.zeros_like(D), where=T > 0)
    x = V**2 / (2.0 * v_0**2)
    return T * np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))


def tighten(sc, technique: str, gains, p: Point) -> _State:
    """Make every slack tight at ``p`` (u, v = the distances, A^2 = tau R, y at equality) and
    take the SCA linearization there (the local point l of eqs. (47)-(49));
    returns the state with its true E_tot [J]."""
    q = p.q
    qn = q[:-1]
    v_l = distances(qn, sc.q_U, sc.H_A, sc.H_U)
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    u_l = distances(qn, q_I, sc.H_A, sc.H_I) if technique != "no_irs" and len(q_I) else None
    out = segment_rates(gains, sc, q, technique, grad=True)
    R_l, dR_dv = out[0] / 1e6, out[1] / 1e6
    dR_du = out[2] / 1e6 if len(out) == 3 else None
    if technique == "matching":
        assert p.eta is not None  # a matching point carries its eta
        carrier = p.eta
    else:
        carrier = p.tau
    A_l = np.sqrt(np.maximum(carrier, 0.0) * R_l)
    y_l = _y_equality(p.T, segment_lengths(q), sc.v_0)
    lin = problems.Linearization(A_l, y_l, q, R_l, dR_dv, dR_du, u_l, v_l)
    return _State(p, lin, trajectory_energy(q, p.T, p.tau, sc))


def _iterate(
    l,
    st: _State,
    objective,
    status,
    solve_s,
    build_s,
    refinement=0,
    ipm=0,
    recovery="",
    coarsening=1,
) -> Iterate:
    p = st.point
    return Iterate(
        l,
        p.q,
        p.T,
        p.tau,
        p.eta,
        st.lin.A_l,
        float(objective),
        st.energy_j,
        status,
        float(solve_s),
        float(build_s),
        refinement,
        int(coarsening),
        int(ipm),
        recovery,
    )


def _point_from(values: dict, matching: bool, sc) -> Point:
    """The primal point of a solved subproblem, made exactly feasible for the linear
    constraints of (P4)/(P6) that an interior-point method meets only to its tolerance
    (~1e-8 relative): endpoints set exactly, then :func:`with_feasible_times`.  Every move
    is of the size of the solver's residuals."""
    q = np.array(values["q"], float)
    q[0], q[-1] = sc.q_0, sc.q_F
    return with_feasible_times(
        sc, q, values["T"], values["tau"], values["eta"] if matching else None
    )


def _sca(
    sc,
    technique: str,
    gains,
    options,
    backend,
    st: _State,
    l: int,
    refinement: int,
    Q_eff,
    coarsening: int = 1,
    before: str = "",
    l_st: int | None = None,
    fallback: _State | None = None,
):
    """Algorithm 1's loop from the state ``st`` (iterate ``l_st``, default ``l``): at most
    ``options.max_iterations`` SCA steps of ``backend`` (docs/design.md section 9), numbered
    on from ``l``, each verified and yielded.  Returns (last verified state, the number of its
    iterate, the last iteration number used, status, converged): the two numbers differ only
    when the loop ends at an exact iterate after an extrapolated one was yielded.

    With ``options.acceleration == "extrapolation"``, each solved step x_l from the point
    x_prev it was linearized at is followed by :func:`extrapolate.extrapolate`; a point it
    returns that verifies is yielded (status ``extrapolated``) and the next subproblem is
    linearized there.  The stopping test stays the paper's, on two consecutive exact solves:
    a step from an extrapolated point whose decrease is below epsilon is followed by one
    plain step, and the loop stops only when that one also decreases E_tot by less than
    epsilon.  A subproblem linearized at an extrapolated point that the solver does not
    solve, or whose solution fails verification, is solved again from the last exact
    iterate, and extrapolation is off for the rest of this call (a refinement to a new N
    starts a new call); the ``recovery`` of the next iterate says so, and its
    ``ipm_iterations`` include the failed solve's.  Only the exact solves that yield an
    iterate count against ``max_iterations`` (the failed one does not; it happens at most
    once per call), and no point is extrapolated after the last of them, so the result is
    always an exact iterate.

    ``coarsening`` is recorded in every iterate (> 1: the coarse phase, ``sc`` the coarse
    scenario of solvers/coarse.py).  ``before`` says why this call starts from the initial
    point (iterate ``l_st`` = 0) after a coarse phase that gave no start at N, while the
    numbering goes on from ``l``: it goes into the first iterate's ``recovery`` (followed
    by ", solved from the initial point"), or into the status when no iterate follows.
    ``fallback`` (the initial point, iterate 0) is where the loop starts again when its
    first subproblem, linearized at a ``resampled`` start, is not solved or its solution
    not verified; the next iterate's ``recovery`` says so."""
    matching = technique == "matching"
    status, converged = INITIAL, False
    use_x = options.acceleration == "extrapolation"
    beta = extrapolate.BETA_START
    l_st = l if l_st is None else l_st  # the number of st's iterate
    exact, l_exact = None, l_st  # the last exact iterate (and its number) when st is
    # extrapolated
    recovery, carried_ipm = "", 0  # what the failed solve from an extrapolated point left
    solves = 0
    while solves < options.max_iterations:
        step = backend.step(st.lin)
        status, solve_s, build_s = step.status, step.solve_s, step.build_s
        tb = time.perf_counter()
        cand = None
        restored = ""
        if status in SOLVED_STATUSES:
            cand = tighten(sc, technique, gains, _point_from(step.values, matching, sc))
            ok, res, data = _verify(sc, technique, Q_eff, cand, options)
            if not ok and _only_data_short(res, data, Q_eff):
                # the solver's data constraint met to its tolerance only: raise each short
                # UE's times by the missing fraction (<= DATA_REPAIR_RTOL) and verify again
                short = float(np.max(np.asarray(Q_eff, float) - data))
                cand = tighten(
                    sc, technique, gains, with_data(sc, technique, cand.point, Q_eff, gains)
                )
                ok, res, _ = _verify(sc, technique, Q_eff, cand, options)
                restored = f"data short by {short:.3g} Mbit restored by raising times"
            if not ok:
                status, cand = f"{status} but not verified ({_bad(res)})", None
        if cand is None and fallback is not None:
            # the first subproblem from the resampled coarse result failed: the run at N
            # starts again from the initial point, as without a coarse phase
            failed = f"{status} ({step.recovery})" if step.recovery else status
            recovery = (
                f"{failed} from the resampled iterate {l_st}, solved again from the initial point"
            )
            st, l_st, fallback = fallback, 0, None
            carried_ipm += step.ipm_iterations
            continue
        if cand is None:
            if exact is None:
                tried = "; ".join(x for x in (recovery, step.recovery) if x)
                if tried:
                    status = f"{status}; recovery tried: {tried}"
                if before:
                    status = f"{status}; before it, {before}"
                break
            # the extrapolated point gave a subproblem the solver could not handle: back to
            # the last exact iterate, extrapolation off for the rest of this call
            failed = f"{status} ({step.recovery})" if step.recovery else status
            recovery = (
                f"{failed} from the extrapolated iterate {l}, solved again from iterate {l_exact}"
            )
            st, exact, use_x, l_st = exact, None, False, l_exact
            carried_ipm += step.ipm_iterations
            continue
        solves += 1
        build_s += time.perf_counter() - tb
        l += 1
        first = f"{before}, solved from the initial point" if before else ""
        rec = "; ".join(x for x in (first, recovery, step.recovery, restored) if x)
        yield _iterate(
            l,
            cand,
            step.objective_j,
            status,
            solve_s,
            build_s,
            refinement,
            step.ipm_iterations + carried_ipm,
            rec,
            coarsening,
        )
        l_st = l
        recovery, carried_ipm, before, fallback = "", 0, "", None
        gain = (st.energy_j - cand.energy_j) / st.energy_j
        from_extrapolated = exact is not None
        prev, st, exact = st, cand, None
        if gain < options.epsilon:
            if not from_extrapolated:
                converged = True
                break
            continue  # the paper's test needs two consecutive exact iterates: one more step
        if not use_x or solves == options.max_iterations:
            continue  # no exact step would follow: the result is an exact iterate
        tb = time.perf_counter()
        point, beta = extrapolate.extrapolate(
            sc, technique, prev.point, cand.point, cand.energy_j, Q_eff, gains, beta, options.no_fly
        )
        if point is None:
            continue
        est = tighten(sc, technique, gains, point)
        if _verify(sc, technique, Q_eff, est, options)[0]:
            l += 1
            exact, l_exact, st, l_st = cand, l - 1, est, l
            yield _iterate(
                l,
                est,
                np.nan,
                EXTRAPOLATED,
                0.0,
                time.perf_counter() - tb,
                refinement,
                coarsening=coarsening,
            )
    return st, l_st, l, status, converged


def _coarse_phase(sc, technique: str, gains, options, st: _State, Q_eff):
    """Coarse-to-fine in N (solvers/coarse.py): Algorithm 1 from the initial state ``st``
    on the merged segments, then its last verified iterate resampled to the problem's N.
    Returns (the state to go on from at N, the number of its iterate, the last iteration
    number used, what went wrong for :func:`_sca`'s ``before``): the resampled state
    (yielded with status ``resampled``; its ``recovery`` says how a coarse phase that did not
    converge ended) and "", or, when the coarse phase gave no verified start at N, ``st``
    itself (iterate 0) and what happened.  ``max_iterations`` bounds the coarse phase's
    solves like any SCA run."""
    f, N = int(options.coarse_to_fine), st.point.T.size
    sc_c, p_c = coarse.coarsen(sc, technique, st.point, f, Q_eff, gains)
    st_c = tighten(sc_c, technique, gains, p_c)
    ok, res, _ = _verify(sc_c, technique, Q_eff, st_c, options)
    if not ok:
        return st, 0, 0, f"the coarse start was not verified ({_bad(res)})"
    backend = _backend(sc_c, technique, Q_eff, options)
    st_c, _, l, status, converged = yield from _sca(
        sc_c, technique, gains, options, backend, st_c, 0, 0, Q_eff, coarsening=f
    )
    if l == 0:
        return st, 0, 0, f"the coarse phase stopped at once ({status})"
    tb = time.perf_counter()
    cand = tighten(
        sc, technique, gains, coarse.refine_to(sc, technique, st_c.point, f, N, Q_eff, gains)
    )
    ok, res, _ = _verify(sc, technique, Q_eff, cand, options)
    why = "" if ok else f"not verified ({_bad(res)})"
    if ok and not extrapolate.outside_no_fly(cand.point.q, options.no_fly, sc.Delta_max):
        # verified, but the cvxpy backend's restriction of the zones would not hold there
        why = "a waypoint within r_safe of a no-fly zone"
    if why:
        return st, 0, l, f"the coarse result resampled to N = {N}: {why}"
    # a coarse phase that stopped short (iteration limit, a solver stop) still gave a
    # verified start; the resampled iterate says how it ended
    ended = (
        ""
        if converged
        else (
            f"the coarse phase ended without converging ({status}), resampled from its last "
            f"verified iterate"
        )
    )
    l += 1
    yield _iterate(l, cand, np.nan, RESAMPLED, 0.0, time.perf_counter() - tb, recovery=ended)
    return cand, l, l, ""


def _verify(sc, technique: str, Q_mbit, st: _State, options):
    """:func:`verify` of the state's point against data ``Q_mbit`` [Mbit], with the rates
    :func:`tighten` took at it and the no-fly zones of ``options``."""
    p = st.point
    return verify(
        sc, technique, Q_mbit, p.q, p.T, p.tau, p.eta, R_mbps=st.lin.R_l, no_fly=options.no_fly
    )


#: the largest relative data shortfall of a solved subproblem's point that is restored by
#: raising times (solvers/initial.with_data) instead of failing verification [-]: a few
#: times Clarabel's tolerances; measured on hover-only layouts (q_0 = q_F above the UE),
#: solved points missed Q by 1e-6 ... 4e-6 of Q beyond verification's RTOL = 1e-6
DATA_REPAIR_RTOL = 1e-4


def _only_data_short(res: dict, data, Q_eff) -> bool:
    """Whether the delivered data is the only residual that fails, short of ``Q_eff`` [Mbit]
    by at most :data:`DATA_REPAIR_RTOL` of it for every UE."""
    bad = [k for k, v in res.items() if not v <= 0.0]
    Q = np.asarray(Q_eff, float)
    return bad == ["data_mbit"] and bool(np.all(data >= Q * (1.0 - DATA_REPAIR_RTOL)))


def _bad(res: dict) -> str:
    return ", ".join(f"{k}={v:.3g}" for k, v in res.items() if not v <= 0.0)


def solve(sc, technique: str, Q_mbit, options, start=None) -> Iterator[Record]:
    """Algorithm 1 for ``technique`` in {general, matching, no_irs} at data ``Q_mbit`` [Mbit].

    Stops when E_tot decreases by a fraction below ``options.epsilon`` (``converged``) or
    after ``options.max_iterations`` (not converged; ``status`` is then the last subproblem's
    Solved/AlmostSolved).  Every iterate is verified against the original problem (those of
    the coarse phase of ``options.coarse_to_fine``, solvers/coarse.py, against the coarse
    problem: :func:`_coarse_phase`; the result is always an iterate at N); a Clarabel
    status other than Solved or AlmostSolved after the recovery of
    :class:`problems.ConicSolver`, or an iterate that fails verification, stops the loop
    (from an extrapolated point it is first solved again from the last exact iterate:
    :func:`_sca`), and the last verified iterate is the result, with that status recorded
    (``pipeline.study.outcomes.judge`` tells the three apart).

    With ``options.discretization == "converged"``, a converged SCA whose path budget
    N Delta_max binds goes on from its point resampled to 1.5 N segments (solvers/refine.py:
    one iterate with status ``refined``, verified like every other; iteration numbers run
    on, each iterate records its refinement), until the budget is slack and E_tot changed by
    less than 0.1 % (``discretization_converged``) or the next N would exceed
    ``options.N_max`` (not discretization-converged).  ``max_iterations`` bounds each SCA
    run apart: the coarse phase, the run at N, each refinement's.  A subproblem that
    Clarabel cannot solve accurately while the
    budget binds (every segment at Delta_max: measured, matching at Q = 600 Mbit and
    N = 492 returned AlmostSolved with a segment 7.6e-6 m too long) is refined from the
    last verified iterate too; with a slack budget it ends the run like any solver stop.

    ``start``: a plan (q, T, tau, eta) of the same case at other margins to start from
    instead of ``options.initial`` (:func:`pipeline.solvers.initial.warm_start`, a step of
    the reliability search), on its own N and without the coarse phase (it starts near
    its optimum already).
    """
    t0 = time.perf_counter()
    Q = np.asarray(Q_mbit, float)
    Q_eff = Q + np.asarray(options.chi_mbit, float)  # [K] or all alike
    gains = link_gains(sc)
    if technique == "no_irs":
        gains = gains.without_irs()
    tb = time.perf_counter()
    first = (
        initial_point(sc, technique, Q_eff, options, gains)
        if start is None
        else warm_start(sc, technique, start, Q_eff, gains)
    )
    st = tighten(sc, technique, gains, first)
    # verified like any iterate: a start that misses a constraint is a bug
    ok, res, _ = _verify(sc, technique, Q_eff, st, options)
    if not ok:
        raise ValueError(
            "the initial point ("
            + (f"solver.initial = {options.initial!r}" if start is None else "warm start")
            + ") misses "
            f"a constraint: {_bad(res)}"
        )
    yield _iterate(0, st, np.nan, INITIAL, 0.0, time.perf_counter() - tb)
    l_st: int | None  # None: _sca starts at iterate l
    l, l_st, note, fallback = 0, 0, "", None
    if start is None and coarse.applies(sc, st.point, options):
        initial = st
        st, l_st, l, note = yield from _coarse_phase(sc, technique, gains, options, st, Q_eff)
        fallback = initial if st is not initial else None
    backend = _backend(sc, technique, Q_eff, options)
    refining = options.discretization == "converged"
    refinement, previous_E, disc_converged = 0, None, None
    while True:
        st, l_result, l, status, converged = yield from _sca(
            sc,
            technique,
            gains,
            options,
            backend,
            st,
            l,
            refinement,
            Q_eff,
            before=note,
            l_st=l_st,
            fallback=fallback,
        )
        note, l_st, fallback = "", None, None
        if not refining:
            break
        binds = refine.budget_binds(st.point.q, sc.Delta_max)
        stopped = not converged and status not in SOLVED_STATUSES
        if not (converged or (stopped and binds)):  # an SCA stop with a slack budget, or
            break  # the iteration limit: the outcome says so
        settled = previous_E is not None and abs(
            previous_E - st.energy_j
        ) < refine.ENERGY_RTOL * abs(st.energy_j)
        if converged and not binds and (refinement == 0 or settled):
            disc_converged = True
            break
        M = refine.next_N(st.point.T.size)
        if M > options.N_max:
            disc_converged = False if converged else None
            break
        tb = time.perf_counter()
        cand = tighten(
            sc,
            technique,
            gains,
            refine.resample(sc, technique, st.point, M, Q_eff, gains, no_fly=options.no_fly),
        )
        ok, res, _ = _verify(sc, technique, Q_eff, cand, options)
        if not ok:  # the last verified iterate is the result; it stopped short of converging
            status, converged = f"{REFINED} but not verified ({_bad(res)})", False
            break
        previous_E, refinement, l = st.energy_j, refinement + 1, l + 1
        st = cand
        yield _iterate(l, st, np.nan, REFINED, 0.0, time.perf_counter() - tb, refinement)
    p = st.point
    feasible, residuals, data = _verify(sc, technique, Q, st, options)
    # the result is st, iterate l_result (an iteration number, extrapolated points included)
    yield Result(
        technique,
        Q,
        st.energy_j,
        p.q,
        p.T,
        p.tau,
        p.eta,
        data,
        feasible,
        converged,
        l_result,
        status,
        time.perf_counter() - t0,
        residuals,
        refinement,
        disc_converged,
    )


def _backend(sc, technique: str, Q_eff, options):
    """The subproblem formulation of ``options.backend`` (docs/design.md section 9)."""
    if options.backend == "cvxpy":
        from pipeline.solvers.cvxpy_problems import (
            CvxpyBackend,
        )  # cvxpy is imported only when chosen

        return CvxpyBackend(sc, technique, Q_eff, options.no_fly)
    if options.no_fly:
        raise ValueError("solver.no_fly needs solver.backend = 'cvxpy'")
    return problems.DirectBackend(sc, technique, Q_eff)


def stage(technique: str, sc, Q_mbit, options, start=None) -> Iterator[Record]:
    """The registry's entry point (:mod:`pipeline.study.techniques`): :func:`solve`."""
    return solve(sc, technique, Q_mbit, options, start)
