"""Problem-size limits: the work a study asks for, estimated from its scenario before anything
is solved, and the limits it must stay within (README, "Limits").

Pure computation on :class:`~pipeline.study.schema.Scenario` /
:class:`~pipeline.study.schema.SolverOptions` (no solver import).  The estimates follow the
construction of the solvers:

* N, the segments of the SCA initial point (solvers/initial.py): every leg of the path
  q_0 -> UEs -> q_F gets ceil((1 + N_headroom) L_leg / Delta_max) segments, and each UE
  N_hover hover segments.  The visiting order is the shortest open path (solvers/tsp.py); we
  take the nearest-neighbour order instead, which is never shorter than the path the solver
  flies (the exact order is the shortest; the heuristic improves on this very order), so
  ``segments_bound`` is an upper bound: N <= ceil((1 + h) L_nn / Delta_max) + (K + 1) + N_hover K.
* The conic program of one SCA iteration (solvers/problems.py): ``conic_size`` counts its
  variables, rows of s = b - A x, cones and nonzeros of A exactly.
* Memory: measured peak RSS of one SCA run (Clarabel's KKT factor, the assembled problem, the
  iterates) is a 90 MB base plus 530-600 bytes per nonzero of A, for every technique and N from
  328 to 6280 (matching: 110 MB at 60 k nonzeros, 395 MB at 576 k, 714 MB at 1.15 M); we use
  100 MB + 600 B per nonzero.  The general technique also evaluates its rate as a sum over
  the 2^(W+1) LoS states (model/rate.py), about six [N x 2^(W+1)] float arrays at once
  (measured: 424 MB for the rates and gradients at N = 328, W = 14; six arrays are 492 MB).
* Time (for the choice of N_MAX, not checked): one Clarabel solve costs about 10-25 us per
  nonzero of A (matching: 0.37 s at N = 328, 4.1 s at 1268, 14 s at 3147 and 6280), so a
  matching case at N = 20,000 (3.7 M nonzeros) takes about a minute per SCA iteration, an
  hour for a case of 50 iterations.
* The exact open-path TSP (Held-Karp, solvers/tsp.py) keeps two [2^P x P] tables of 8-byte
  entries and takes O(2^P P^2) Python steps: measured 0.3 s at P = 12 (0.8 MiB), 1.5 s at 14
  (3.5 MiB), 7.7 s at 16 (16 MiB); 20 points take about a minute and 26 points 13 GiB.
* The Monte Carlo of a rate study (model/montecarlo.py) draws [draws x W x M] amplitudes per
  position, about six such float arrays at once, and costs about 2.5e-7 s per draw and IRS
  element (Fig. 2: 51 positions x 2000 draws x M = 500 in 13 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: largest number of SCA segments N [-]: the paper's scale is 328 (515 with N_headroom = 1)
N_MAX = 20_000
#: largest number of cones of one SCA subproblem [-] (matching at N_MAX, K = 3, W = 4: 480 k)
CONES_MAX = 1_000_000
#: largest estimated memory of one case [bytes]
MEMORY_MAX = 4 * 2**30
#: largest tsp_heuristic_above: the exact TSP costs 1.5 s and 3.5 MiB at 14 points
TSP_EXACT_MAX = 14
#: largest solver.coarse_to_fine: merging more than 16 segments is never useful (8 already
#: ended fig7 cases up to 3.4e-3 higher, solvers/coarse.py), and a larger value leaves fewer
#: than 16 coarse segments at any N below 256, where the coarse phase is skipped anyway
COARSE_TO_FINE_MAX = 16
#: most UEs and most IRSs of one scenario [-]: the cone limit bounds them only for the SCA
#: techniques that model them, and the physics checks at load grow with K and W whatever
#: the technique (measured: 5,000 IRSs took 95 s and 2 GB; K = W = 500 89 s and 6 GB;
#: K = W = 200 7.8 s and 461 MB), for every kind of study
UE_MAX = 200
IRS_MAX = 200
#: most no-fly zones (solver.no_fly): each adds N + 1 linear rows to every subproblem, so 16
#: zones at N = 328 add ~5,000 rows, less than the matching problem's cones (7,877)
NO_FLY_MAX = 16
#: largest Monte Carlo work of a rate study: positions x draws x W x M [-] (about 40 min)
MC_WORK_MAX = 10**10
#: most simulated flights of one verification (pipeline/model/delivery.py) [-]: the flights go in
#: blocks of 100, so memory stays a few MB at any F; the time is linear in F, measured per
#: 1,000 flights at N = 328, K = 3, W = 4 on 2 shared cores: 0.13 s (general) to 0.25 s
#: (matching) at load ~3, 0.5-1.7 s at load ~8 (python -m pipeline bench --verifier), so
#: 100,000 flights take 15 s to 3 min per case and setting; the standard error of P(Q met)
#: is then at most 0.0016
MAX_FLIGHTS = 100_000
#: most plan-verify steps of one reliability search ([reliability] max_steps) [-]
MAX_RELIABILITY_STEPS = 20
#: smallest side of a static-blockage cell [m]: far below any building (a cell this small
#: already gives every segment its own LoS state, i.e. ``independent`` blockage), and it keeps
#: q / cell a plain number (far smaller cells overflow the cell index, which would put every
#: segment into one cell)
BLOCKAGE_CELL_MIN_M = 0.01
#: largest number of cases of one study, techniques x Q_mbit x every other [sweep] axis [-].
#: Fig. 7 is 36 cases in about 7 CPU-minutes, so 2,000 such cases are about 6.5 CPU-hours;
#: the bound is checked before the product is formed (a 10^9-point grid is refused at once)
CASES_MAX = 2_000
#: deployments of one kind = "deployments" study: each is drawn and checked at load (measured
#: on 2 busy cores: 1,000 in 4 s, so 10,000 in about 40 s) and has techniques x Q cases of
#: 3-50 s each; 10,000 x 8 cases is about 4 CPU-days, a cluster's job, not an accident
DEPLOYMENTS_MAX = 10_000

_BASE_BYTES = 100 * 2**20  # interpreter, numpy, scipy, clarabel, cvxpy-free solver stage
_BYTES_PER_NNZ = 600
_STATE_ARRAYS = 6  # [N x states] float arrays alive at once in model.rate.expected_rate
_MC_ARRAYS = 6  # [draws x W x M] float arrays alive at once in model.montecarlo


@dataclass(frozen=True)
class ConicSize:
    """Size of the conic program of one SCA iteration (solvers/problems.py build)."""

    variables: int
    rows: int
    cones: int
    nnz: int


def nearest_neighbour_length(sc) -> float:
    """Length [m] of the open path q_0 -> UEs in nearest-neighbour order -> q_F, starting at
    the UE nearest to q_0 (an upper bound on the length of the SCA initial path)."""
    pts = np.asarray(sc.q_U, float).reshape(-1, 2)
    here = np.asarray(sc.q_0, float)
    left = np.ones(len(pts), bool)
    total = 0.0
    for _ in range(len(pts)):
        d = np.where(left, np.linalg.norm(pts - here, axis=1), np.inf)
        j = int(np.argmin(d))
        total += float(d[j])
        left[j] = False
        here = pts[j]
    return total + float(np.linalg.norm(np.asarray(sc.q_F, float) - here))


#: what the segment estimates return for a path whose length or count overflows a float
#: (e.g. q_0 = (-1e308, 0), q_F = (1e308, 0), or Delta_max = 1e-308): "more than any limit"
_UNBOUNDED = 10**18


def _segments(path_m: float, headroom: float, Delta_max: float, offset: float = 0.0) -> int:
    """ceil((1 + headroom) path / Delta_max - offset) [-], or :data:`_UNBOUNDED` where that
    is not a finite number below it."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        x = (1.0 + headroom) * np.float64(path_m) / Delta_max - offset
    if not math.isfinite(x) or x >= _UNBOUNDED:
        return _UNBOUNDED
    return int(math.ceil(x))


def segments_bound(sc, options, length_m: float | None = None) -> int:
    """Upper bound on the number of segments N of the SCA initial point [-]."""
    with np.errstate(over="ignore", invalid="ignore"):
        L = nearest_neighbour_length(sc) if length_m is None else length_m
    K = len(sc.q_U)
    return min(
        _segments(L, options.N_headroom, sc.Delta_max) + (K + 1) + options.N_hover * K, _UNBOUNDED
    )


def segments_lower_bound(sc, options) -> int:
    """N is at least this [-]: the straight line q_0 -> q_F, plus the hover segments."""
    with np.errstate(over="ignore", invalid="ignore"):
        L = float(np.linalg.norm(np.asarray(sc.q_F, float) - np.asarray(sc.q_0, float)))
    return min(
        _segments(L, options.N_headroom, sc.Delta_max, 1e-9) + options.N_hover * len(sc.q_U),
        _UNBOUNDED,
    )


def conic_size(N: int, K: int, W: int, technique: str) -> ConicSize:
    """Variables, rows, cones and nonzeros of the subproblem (P5)/(P7) with N segments.

    ``technique``: ``general``, ``matching`` or ``no_irs`` (low complexity solves no conic
    program: zeros).  The counts follow solvers/problems.py block by block.
    """
    if technique not in ("general", "matching", "no_irs"):
        return ConicSize(0, 0, 0, 0)
    matching = technique == "matching"
    use_u = technique != "no_irs" and W > 0
    NK, NW, NWK = N * K, N * W, N * W * K
    nA = NWK if matching else NK
    # matching has no tau variable (tau = sum_w eta is substituted) and no eta >= 0 rows
    # (implied by the rate cones); general and no IRS keep tau >= 0 (solvers/problems.py)
    variables = (
        2 * (N + 1)
        + 6 * N
        + NK
        + (0 if matching else NK)
        + nA
        + (NWK if matching else 0)
        + (NW if use_u else 0)
    )
    nonneg = 3 * N + K + (0 if matching else NK)
    rows = 4 + nonneg + 3 * N + (4 * NW if use_u else 0) + 4 * NK + 3 * N + 3 * nA + 6 * N + 3 * N
    n_nonneg_blocks = 4 if matching else 5
    cones = 1 + n_nonneg_blocks + N + (NW if use_u else 0) + NK + N + nA + 2 * N + N
    # nonzeros: bounds and sums (TDMA over eta in matching), data constraint, SOC of D,
    # distances u/v, D^2/T, rate, the two cones of y, the power cone
    nnz = 4 + N + 2 * N + N * (1 + (W * K if matching else K)) + (0 if matching else NK) + nA
    nnz += 5 * N + (3 * NW if use_u else 0) + 3 * NK + 5 * N
    if matching:
        nnz += 7 * NWK  # (eta, R-tilde(v, u), A)
    else:
        nnz += NK * (2 * (2 + (W if use_u else 0)) + 1)  # (tau, R-tilde(v, u_1..u_W), A)
    nnz += 5 * N + 11 * N + 3 * N
    return ConicSize(int(variables), int(rows), int(cones), int(nnz))


def memory_bytes(N: int, K: int, W: int, technique: str) -> int:
    """Estimated peak memory of one case [bytes] (see the module docstring)."""
    size = conic_size(N, K, W, technique)
    states = 2 ** (W + 1) if technique == "general" else 4
    return int(_BASE_BYTES + _BYTES_PER_NNZ * size.nnz + _STATE_ARRAYS * 8 * N * states)


def loiter_segments(sc, options, Q_mbit: float) -> int:
    """Segments of a ``low_complexity_speed`` plan at Q_mbit (+ chi) per UE [-], an
    estimate: its tour (at most the nearest-neighbour path's length) and its loiters, which
    last at most the time of each UE's data at the rate with the UAV right above it
    (through its nearest IRS, model.rate eq. (19)), flown at V_me in legs of Delta_max."""
    from pipeline.model.channel import link_gains
    from pipeline.model.power import max_endurance_speed
    from pipeline.model.rate import rate_no_irs, rate_paired, segment_distances

    q_U = np.asarray(sc.q_U, float).reshape(-1, 2)
    above = np.vstack([q_U, q_U[-1:]])  # the UAV above each UE (segment k at q_U[k])
    with np.errstate(all="ignore"):
        d_U, d_I = segment_distances(sc, above)
        g = link_gains(sc)
        if len(sc.q_I):
            pair = np.argmin(np.linalg.norm(q_U[:, None] - np.asarray(sc.q_I)[None], axis=2), 1)
            R = np.diag(rate_paired(g, d_U, d_I, pair)) / 1e6
        else:
            R = np.diag(rate_no_irs(g.without_irs(), d_U)) / 1e6
        loiter_s = float(np.sum((Q_mbit + np.asarray(options.chi_mbit, float)) / R))
        metres = nearest_neighbour_length(sc) + max_endurance_speed(sc) * loiter_s
    return _segments(metres, 0.0, sc.Delta_max)


def monte_carlo_bytes(sc, draws: int) -> int:
    """Estimated peak memory of the Monte Carlo at one position [bytes]."""
    return int(_BASE_BYTES + _MC_ARRAYS * 8 * draws * max(len(sc.q_I), 1) * sc.M)


#: Fig. 2 positions per rate study [-]: every per-position array is allocated at once, about
#: 10 bytes per position; Fig. 2 uses 51
RATE_POINTS_MAX = 100_000
#: largest length [m] the model takes: Delta_max, the UAV positions of a rate study, and the
#: centres and radii of solver.no_fly.  Squares of lengths enter the no-fly margins and the
#: subproblem data, which overflow far above this; 1e6 m solves, and the paper's scenario is
#: 100 m x 100 m
LENGTH_MAX_M = 1e6


def _num(x) -> str:
    return "an overflowing number of" if x >= _UNBOUNDED else f"{x:,}"


def _gib(b: float) -> str:
    return f"{b / 2**30:.1f} GiB"


def _too_many_cones(t: str):
    """``fails(scenario, solver)`` for ``cause``: technique ``t``'s conic program has more
    than :data:`CONES_MAX` cones."""
    return lambda s, o: (
        conic_size(segments_bound(s, o), len(s.q_U), len(s.q_I), t).cones > CONES_MAX
    )


def _too_much_memory(t: str):
    """``fails(scenario, solver)`` for ``cause``: technique ``t``'s conic program needs more
    than :data:`MEMORY_MAX` bytes."""
    return lambda s, o: memory_bytes(segments_bound(s, o), len(s.q_U), len(s.q_I), t) > MEMORY_MAX


def study_size_problem(study, cause) -> str | None:
    """The one-line reason why ``study`` exceeds a limit, or None (the study checks raise it as a
    :class:`pipeline.study.schema.ConfigError`; this module imports nothing of the study schema).

    ``cause(fails, keys)`` names the study keys among ``keys`` that make the predicate
    ``fails(scenario, solver)`` true (:func:`pipeline.study.values.cause_finder`), for the message.
    """
    src = study.source or study.name
    opt = study.solver
    if opt.tsp_heuristic_above > TSP_EXACT_MAX:
        return (
            f"{src}: solver.tsp_heuristic_above = {opt.tsp_heuristic_above} is "
            f"not allowed; expected at most {TSP_EXACT_MAX} (the exact TSP keeps "
            f"2^P x P tables and takes O(2^P P^2) steps: 1.5 s at 14 points, "
            f"about a minute at 20, 13 GiB at 26)"
        )
    if opt.coarse_to_fine > COARSE_TO_FINE_MAX:
        return (
            f"{src}: solver.coarse_to_fine = {opt.coarse_to_fine} is not allowed; "
            f"expected at most {COARSE_TO_FINE_MAX} (segments merged per coarse segment; "
            f"README, Limits)"
        )
    sc, K, W = study.scenario, len(study.scenario.q_U), len(study.scenario.q_I)
    counts = count_problem(src, K, W, "scenario.q_U", "scenario.q_I")  # every kind of study
    if counts is not None:
        return counts
    if study.kind == "rate":
        return _monte_carlo_problem(src, study)
    if study.kind != "sca":
        return None
    if sc.Delta_max > LENGTH_MAX_M:
        return (
            f"{src}: scenario.Delta_max = {sc.Delta_max:g} m is not allowed; expected at "
            f"most {LENGTH_MAX_M:g} m (larger values overflow the conic program's data; "
            f"README, Limits)"
        )
    path_keys = (
        "scenario.Delta_max",
        "solver.N_headroom",
        "solver.N_hover",
        "scenario.q_U",
        "scenario.q_0",
        "scenario.q_F",
    )
    low = segments_lower_bound(sc, opt)
    if low > N_MAX:  # hopeless already: skip the path estimate (it is O(K^2))
        blame = cause(lambda s, o: segments_lower_bound(s, o) > N_MAX, path_keys)
        return (
            f"{src}: {blame}: N >= {_num(low)} segments (the straight line "
            f"q_0 -> q_F and the hover segments) exceeds the limit of "
            f"{_num(N_MAX)} (README, Limits); raise scenario.Delta_max or "
            f"shrink the flight path"
        )
    N = segments_bound(sc, opt)
    if N > N_MAX:
        blame = cause(lambda s, o: segments_bound(s, o) > N_MAX, path_keys)
        return (
            f"{src}: {blame}: N = {_num(N)} segments (estimate) exceeds the "
            f"limit of {_num(N_MAX)} (README, Limits); raise scenario.Delta_max "
            f"or shrink the flight path"
        )
    if opt.discretization == "converged":
        if opt.N_max > N_MAX:
            return (
                f"{src}: solver.N_max = {opt.N_max:,} is not allowed; expected at most "
                f"{_num(N_MAX)} segments (README, Limits)"
            )
        N = max(N, opt.N_max)  # a refinement may reach N_max: size the problem there
    size_keys = path_keys + ("scenario.q_I",)
    if "low_complexity_speed" in study.techniques and study.Q_mbit:
        # its plan's segments grow with the data (the loiters), like an SCA's N: the same
        # limit (a plan of N_MAX segments peaks near 1 GB through archive and verification:
        # measured 6.45 GB at 1.33 M segments)
        Q = max(study.Q_mbit)
        n = loiter_segments(sc, opt, Q)
        if n > N_MAX:
            margins = opt.chi_per_ue(sc.K)
            shown = (
                f"{margins[0]:g}"
                if not isinstance(opt.chi_mbit, tuple)
                else "[" + ", ".join(f"{c:g}" for c in margins) + "]"
            )
            chi = f" + solver.chi_mbit = {shown}" if any(margins) else ""
            return (
                f"{src}: technique 'low_complexity_speed' at Q = {Q:g}{chi} Mbit: its plan "
                f"has about {_num(n)} segments (the tour and its loiters at V_me in legs of "
                f"Delta_max, estimate), more than the limit of {_num(N_MAX)} (README, "
                f"Limits); lower sweep.Q_mbit{' or solver.chi_mbit' if chi else ''} or raise "
                f"scenario.Delta_max"
            )
    for t in study.techniques:
        cones = conic_size(N, K, W, t).cones
        if cones > CONES_MAX:
            blame = cause(_too_many_cones(t), size_keys)
            return (
                f"{src}: {blame}: technique {t!r} with N = {_num(N)} segments, "
                f"K = {K} UEs, W = {W} IRSs has {_num(cones)} cones (estimate), "
                f"more than the limit of {_num(CONES_MAX)} (README, Limits)"
            )
        mem = memory_bytes(N, K, W, t)
        if mem > MEMORY_MAX:
            blame = cause(_too_much_memory(t), size_keys)
            return (
                f"{src}: {blame}: technique {t!r} with N = {_num(N)} segments, "
                f"K = {K} UEs, W = {W} IRSs needs about {_gib(mem)} (estimate), "
                f"more than the limit of {_gib(MEMORY_MAX)} (README, Limits)"
            )
    return None


def count_problem(src: str, K: int, W: int, K_key: str, W_key: str) -> str | None:
    """The one-line reason why K UEs or W IRSs exceed :data:`UE_MAX` / :data:`IRS_MAX`, or
    None; from the numbers alone, before any layout is drawn or checked."""
    for key, n, most, what in ((K_key, K, UE_MAX, "UEs"), (W_key, W, IRS_MAX, "IRSs")):
        if n > most:
            return (
                f"{src}: {key}: {_num(n)} {what} is not allowed; expected at most "
                f"{_num(most)} (README, Limits)"
            )
    return None


def cases_problem(
    src: str, n_techniques: int, n_Q: int, axes, fewer: str = "sweep fewer values"
) -> str | None:
    """The one-line reason why a study of ``n_techniques`` x ``n_Q`` x the ``axes``
    (``[(key, number of values), ...]``) has more than :data:`CASES_MAX` cases, or None;
    ``fewer`` says what to do about it."""
    n = n_techniques * n_Q * math.prod(k for _, k in axes)
    if n <= CASES_MAX:
        return None
    sizes = " x ".join(
        [f"{n_techniques} techniques", f"{n_Q} Q_mbit"] + [f"{k} {key}" for key, k in axes]
    )
    return (
        f"{src}: sweep: {sizes} = {_num(n)} cases exceeds the limit of {_num(CASES_MAX)} "
        f"cases per study (README, Limits); {fewer}"
    )


def _monte_carlo_problem(src, study) -> str | None:
    sc, rc = study.scenario, study.rate
    if rc.points > RATE_POINTS_MAX:
        return (
            f"{src}: rate.points = {rc.points:,} is not allowed; expected at most "
            f"{RATE_POINTS_MAX:,} positions (Fig. 2 uses 51; README, Limits)"
        )
    span = max(abs(rc.x_min), abs(rc.x_max))
    if span > LENGTH_MAX_M:
        return (
            f"{src}: rate.x_min = {rc.x_min:g}, rate.x_max = {rc.x_max:g} is not allowed; "
            f"expected UAV positions within {LENGTH_MAX_M:g} m of the origin (README, Limits)"
        )
    W = max(len(sc.q_I), 1)
    mem = monte_carlo_bytes(sc, rc.draws)
    if mem > MEMORY_MAX:
        return (
            f"{src}: rate.draws = {rc.draws}, scenario.M = {sc.M}, W = {W} IRSs: "
            f"the Monte Carlo needs about {_gib(mem)} per position (estimate), "
            f"more than the limit of {_gib(MEMORY_MAX)} (README, Limits)"
        )
    work = rc.points * rc.draws * W * sc.M
    if work > MC_WORK_MAX:
        return (
            f"{src}: rate.points = {rc.points}, rate.draws = {rc.draws}, "
            f"scenario.M = {sc.M}, W = {W} IRSs: the Monte Carlo draws "
            f"{work:.3g} amplitudes, more than the limit of {MC_WORK_MAX:.0e} "
            f"(about 40 minutes; README, Limits)"
        )
    return None
