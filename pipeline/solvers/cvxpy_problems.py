"""The convex subproblems of Algorithm 1 written with cvxpy atoms (``solver.backend =
"cvxpy"``): (P5) general IRS usage, (P7) IRS matching and the no-IRS benchmark.

The same mathematics as the hand-assembled standard form of solvers/problems.py, written so
that a researcher can read and extend it (docs/design.md section 9 adds a no-fly zone step by
step).  Every atom is vectorised: no Python loop runs over the N segments (the loops over the
W IRSs build W expressions).  Clarabel solves it through cvxpy.

Layout of the variables (numpy/cvxpy 2-D, C order):
  q [(N+1) x 2] [m]; T, y, w, D, t1, t2 [N] [s] or [m]; v [N x K];
  general / no IRS: tau, A [N x K] [sqrt(Mbit)]; u [N x W] [m];
  matching: eta, A [(N W) x K], row n W + w (segment n, IRS w); tau [N x K] is the
  expression sum_w eta.

**Rows as in solvers/problems.py** (the arguments are in its docstring): eta >= 0 is implied
by the rate cone A^2 <= eta R-tilde, so eta is not declared ``nonneg`` (cvxpy would add a
sign row for each entry); in matching, tau_nk = sum_w eta_nwk holds at an optimum and is
substituted.  tau >= 0 (general, no IRS) is implied too but kept, for the accuracy of tau
near 0.

**DPP or constants.**  The problem of one SCA run keeps its structure; only the
linearization point l changes.  With DPP (cp.Parameter for every array of the point) cvxpy
compiles once and each iteration only refills the parameters; with constants it compiles a
new problem every iteration.  Measured at N = 328 (default scenario, Q = 100 Mbit, two
iterations at the paper's initial point; ``python -m pipeline bench --compile``), on
the 2-core machine shared with four other jobs (load average 2.6 in run 1, 6-8 in run 2), so
contended.  Build: run 1 counted the formulation and cvxpy's ``compilation_time``; run 2
(the code now) everything of the step but the solver call (also cvxpy's checks, unpacking):

  technique  constants: build/iter   DPP: first compile   DPP: build of later iterations
             run 1    run 2          run 1    run 2       run 1    run 2
  no_irs     0.05 s   0.14 s         9.8 s    21.4 s      0.002 s  0.020 s
  general    0.03 s   0.26 s         26.4 s   61.9 s      0.007 s  0.013 s
  matching   0.14 s   0.17 s         75.5 s   218.4 s     0.003 s  0.023 s

(Clarabel's solve time per iteration is the same for both variants within the noise of the
contended machine: 0.1-1.3 s either way.)  DPP saves at most 0.25 s of build per iteration,
so its first compile pays off only after 180 (no_irs) to 550 (matching) iterations, while
a fig7 case takes 5-66 and the cap is 100: :data:`USE_DPP` is False for every technique.
The switch stays, per technique, for a use with many more iterations per compile.
"""

from __future__ import annotations

import time
import warnings

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from pipeline.model.nofly import no_fly_safe_radius
from pipeline.model.power import delta_b, delta_p
from pipeline.solvers import problems
from pipeline.solvers.problems import Linearization, Step

#: per technique: parametrise with DPP (compile once) or rebuild with constants each
#: iteration; the measurement behind the choice is in the module docstring
USE_DPP = {"general": False, "matching": False, "no_irs": False}

#: cvxpy's status -> the conic solver's (Clarabel's) name, the vocabulary of
#: pipeline.study.outcomes.SOLVED_STATUSES
_STATUS = {
    cp.OPTIMAL: "Solved",
    cp.OPTIMAL_INACCURATE: "AlmostSolved",
    cp.INFEASIBLE: "PrimalInfeasible",
    cp.UNBOUNDED: "DualInfeasible",
    cp.INFEASIBLE_INACCURATE: "AlmostPrimalInfeasible",
    cp.UNBOUNDED_INACCURATE: "AlmostDualInfeasible",
}


def hyperbolic(x, z, v):
    """v_i^2 <= x_i z_i, x_i, z_i >= 0 for vectors x, z, v of one length (a rotated second
    order cone, written as the SOC ||(2 v_i, x_i - z_i)|| <= x_i + z_i)."""
    return cp.SOC(x + z, cp.vstack([2 * v, x - z]), axis=0)


def _flat(X):
    return cp.reshape(X, (X.shape[0] * X.shape[1],), order="C")


def _repeat_rows(N: int, R: int):
    """The [(N R) x N] 0/1 matrix that repeats each of N rows R times (n R + r <- n)."""
    return sp.kron(sp.eye(N), np.ones((R, 1)), format="csr")


def _distance_cones(q_n, points, height: float, d):
    """(P3) eq. (44), (P5) eq. (60): ||(q[n] - p_j, height)|| <= d[n, j] for every segment n
    and point j (UEs or IRSs), q_n [N x 2] the segment starts, d [N x J] its upper bounds."""
    N, J = d.shape
    diff = _repeat_rows(N, J) @ q_n - np.tile(points, (N, 1))  # row n J + j: q[n] - p_j
    return cp.SOC(_flat(d), cp.hstack([diff, np.full((N * J, 1), height)]), axis=1)


class _Data:
    """The arrays of the linearization point l that enter the subproblem (:func:`point_data`):
    ``data(name)`` is the numpy constant, or with DPP a cp.Parameter that :meth:`refill` sets
    to the next point's value."""

    params: dict[str, cp.Parameter]

    def __init__(self, point: dict, dpp: bool):
        self.point, self.dpp, self.params = point, dpp, {}

    def __call__(self, name: str):
        if not self.dpp:
            return self.point[name]
        if name not in self.params:
            value = self.point[name]
            self.params[name] = cp.Parameter(value.shape, name=name, value=value)
        return self.params[name]

    def refill(self, point: dict) -> None:
        self.point = point
        for name, par in self.params.items():
            par.value = point[name]


def point_data(sc, technique: str, lin: Linearization, no_fly) -> dict:
    """The arrays of point l in the layout above, each a constant of the subproblem."""
    N = lin.q_l.shape[0] - 1
    K = np.asarray(sc.q_U).reshape(-1, 2).shape[0]
    matching = technique == "matching"
    d = {}
    if matching:  # [N, W, K] -> [(N W), K]
        # matching needs an IRS (W > 0, checked at load): u and dR/du exist
        assert lin.dR_du is not None and lin.u_l is not None
        W = lin.A_l.shape[1]
        A_l = lin.A_l.reshape(N * W, K)
        d["dR_dv"] = lin.dR_dv.reshape(N * W, K)
        d["dR_du"] = lin.dR_du.reshape(N * W, K)
        vv_l = np.repeat(lin.v_l, W, axis=0)
        uu_l = np.repeat(lin.u_l.reshape(N * W, 1), K, axis=1)
        d["R_0"] = lin.R_l.reshape(N * W, K) - d["dR_dv"] * vv_l - d["dR_du"] * uu_l
    else:
        A_l = lin.A_l
        d["dR_dv"] = lin.dR_dv
        R_0 = lin.R_l - lin.dR_dv * lin.v_l
        if technique == "general" and lin.u_l is not None:  # W > 0: the u_nw terms
            assert lin.dR_du is not None  # the general rate has its IRS gradient
            R_0 = R_0 - np.einsum("nkw,nw->nk", lin.dR_du, lin.u_l)
            # [N, K, W] -> [N, W K], block w = columns w K ... (w + 1) K - 1
            d["dR_du"] = lin.dR_du.transpose(0, 2, 1).reshape(N, -1)
        d["R_0"] = R_0
    d["two_A_l"] = 2.0 * A_l
    d["A_l_sq"] = (A_l**2).sum(axis=0)
    dq_l = np.diff(lin.q_l, axis=0)
    d["two_y_l"] = 2.0 * lin.y_l
    d["Y_0"] = -(lin.y_l**2) - (dq_l**2).sum(axis=1) / sc.v_0**2
    d["dq_l_k2"] = (2.0 / sc.v_0**2) * dq_l
    for i, (x, y, _r) in enumerate(no_fly):
        g = lin.q_l - np.array([x, y])
        d[f"nofly_{i}"] = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    return d


def formulate(sc, technique: str, Q_mbit, N: int, data, no_fly=()):
    """The subproblem (P3)/(P5)/(P7) at point l as a cp.Problem and its variables.

    ``data(name)`` gives each array of :func:`point_data` as a constant or a parameter
    (:class:`_Data`); the DPP rules hold either way (a parameter multiplies a
    variable only elementwise)."""
    q_U = np.asarray(sc.q_U, float).reshape(-1, 2)
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    K, W = q_U.shape[0], q_I.shape[0]
    matching = technique == "matching"
    use_u = technique != "no_irs" and W > 0
    Q = np.asarray(Q_mbit, float)

    q = cp.Variable((N + 1, 2), name="q")
    T = cp.Variable(N, name="T")
    matching_eta = cp.Variable((N * W, K), name="eta") if matching else None
    # (P3) eq. (43): tau >= 0 (implied by the rate cone below, kept: solvers/problems.py);
    # matching: tau = sum_w eta
    tau = (
        _repeat_rows(N, W).T @ matching_eta
        if matching
        else cp.Variable((N, K), nonneg=True, name="tau")
    )
    A = cp.Variable((N * W, K) if matching else (N, K), name="A")
    y, w = cp.Variable(N, name="y"), cp.Variable(N, name="w")
    v = cp.Variable((N, K), name="v")
    u = cp.Variable((N, W), name="u") if use_u else None
    D, t1, t2 = cp.Variable(N, name="D"), cp.Variable(N, name="t1"), cp.Variable(N, name="t2")
    dq = q[1:] - q[:-1]
    ones_K = np.ones((1, K))

    cons = [
        # (P3) eq. (41), (P5) eq. (57): q[1] = q_0, q[N+1] = q_F
        q[0] == np.asarray(sc.q_0, float),
        q[N] == np.asarray(sc.q_F, float),
        # (P3) eq. (42), (P5) eq. (58): Delta_n = ||q[n+1] - q[n]|| <= D_n <= Delta_max,
        # D_n <= V_max T_n
        cp.SOC(D, dq, axis=1),
        D <= sc.Delta_max,
        D <= sc.V_max * T,
        # (P3) eq. (43), (P5) eq. (59): TDMA, sum_k tau_nk <= T_n
        cp.sum(tau, axis=1) <= T,
        # (P3) eq. (44), (P5) eq. (60): d_{U_k,n} <= v_nk (channel of segment n at q[n])
        _distance_cones(q[:-1], q_U, sc.H_A - sc.H_U, v),
        # D_n^2 / T_n <= t1_n: the delta_b term of the objective of (P2), (P3), (P5)
        hyperbolic(t1, T, D),
        # D_n^3 / T_n^2 <= t2_n: the delta_p term, (t2, T, D) in the power cone (1/3)
        cp.PowCone3D(t2, T, D, 1.0 / 3.0),
    ]
    if use_u:  # (P5) eq. (60): d_{I_w,n} <= u_nw
        cons.append(_distance_cones(q[:-1], q_I, sc.H_A - sc.H_I, u))

    # R-tilde of eq. (49), (P5) eq. (62) linearized at (u_l, v_l):
    # R_l + dR/dv (v - v_l) + sum_w dR/du_w (u_w - u_l,w) = R_0 + dR/dv v + sum_w dR/du_w u_w
    if matching:
        # (P7) eq. (72): eta >= 0 is implied by the rate cone; sum_w eta_nwk <= tau_nk holds
        # with equality by the substitution tau = sum_w eta above
        eta = matching_eta
        per_nw = _repeat_rows(N, W)  # row n W + w <- segment n
        u_nw = cp.reshape(u, (N * W, 1), order="C") @ ones_K  # u_nw in every column k
        R_tilde = (
            data("R_0") + cp.multiply(data("dR_dv"), per_nw @ v) + cp.multiply(data("dR_du"), u_nw)
        )
        # (P7) eq. (73)-(74) with R-tilde: A_nwk^2 / eta_nwk <= R-tilde_nwk
        cons.append(hyperbolic(_flat(eta), _flat(R_tilde), _flat(A)))
    else:
        R_tilde = data("R_0") + cp.multiply(data("dR_dv"), v)
        if use_u:
            assert u is not None
            dR_du = data("dR_du")
            for j in range(W):  # the W IRSs (not the segments)
                u_j = cp.reshape(u[:, j], (N, 1), order="C") @ ones_K
                R_tilde = R_tilde + cp.multiply(dR_du[:, j * K : (j + 1) * K], u_j)
        # (P3) eq. (45), (P5) eq. (62) with R-tilde: A_nk^2 / tau_nk <= R-tilde_nk
        cons.append(hyperbolic(_flat(tau), _flat(R_tilde), _flat(A)))

    # (P3) eq. (45) with A-tilde of eq. (47), (P5) eq. (61), (P7) eq. (73):
    # Q_k <= sum_n A-tilde_nk = sum_n (2 A_l A - A_l^2)  (sum over n and w for matching)
    cons.append(cp.sum(cp.multiply(data("two_A_l"), A), axis=0) - data("A_l_sq") >= Q)

    # (P3) eq. (46) with Y-tilde of eq. (48), (P5) eq. (63): T^4 / y^2 <= Y-tilde as
    # T^2 <= y w and w^2 <= Y-tilde,
    # Y-tilde = y_l^2 + 2 y_l (y - y_l) - ||dq_l||^2 / v_0^2 + (2 / v_0^2) dq_l'(q[n+1] - q[n])
    Y_tilde = (
        data("Y_0")
        + cp.multiply(data("two_y_l"), y)
        + cp.sum(cp.multiply(data("dq_l_k2"), dq), axis=1)
    )
    cons += [hyperbolic(y, w, T), cp.square(w) <= Y_tilde]

    # solver.no_fly (docs/design.md section 9): ||q[n] - c|| >= r is not convex; its
    # restriction at q_l, g_n'(q[n] - c) >= r_safe with g_n = (q_l[n] - c) / ||q_l[n] - c||,
    # holds at q_l when q_l is outside, and implies ||q[n] - c|| >= r_safe (Cauchy-Schwarz).
    # r_safe = sqrt(r^2 + (Delta_max / 2)^2) keeps the chord between two such points (length
    # <= Delta_max) outside the circle of radius r.
    for i, (x, yc, r) in enumerate(no_fly):
        g = data(f"nofly_{i}")
        r_safe = no_fly_safe_radius(r, float(np.max(sc.Delta_max)))  # per segment: coarse
        centre = np.tile([x, yc], (N + 1, 1))
        cons.append(cp.sum(cp.multiply(g, q - centre), axis=1) >= r_safe)

    # objective of (P5)/(P7): E_tot with the slacks, sum_n P_c sum_k tau_nk
    # + P_0 (T_n + delta_b t1_n) + delta_p t2_n + P_i y_n  [J]
    energy = (
        sc.P_c * cp.sum(tau)
        + sc.P_0 * (cp.sum(T) + delta_b(sc) * cp.sum(t1))
        + delta_p(sc) * cp.sum(t2)
        + sc.P_i * cp.sum(y)
    )
    variables = {"q": q, "T": T, "tau": tau, "eta": eta if matching else None}
    return cp.Problem(cp.Minimize(energy), cons), variables


class CvxpyBackend:
    """``solver.backend = "cvxpy"``: the subproblem of each SCA iteration formulated with
    :func:`formulate` and solved by Clarabel through cvxpy; :data:`USE_DPP` says whether it
    is compiled once (parameters refilled) or rebuilt with constants each iteration."""

    _problem: cp.Problem | None
    _vars: dict | None
    _data: _Data | None
    _N: int | None

    def __init__(self, sc, technique: str, Q_mbit, no_fly=(), dpp: bool | None = None):
        self.sc, self.technique, self.Q, self.no_fly = sc, technique, Q_mbit, tuple(no_fly)
        self.dpp = USE_DPP[technique] if dpp is None else dpp
        self._problem = self._vars = self._data = None
        self._N = None

    def _solve(self, settings: dict) -> None:
        with warnings.catch_warnings():  # an inaccurate solution is AlmostSolved below
            warnings.filterwarnings("ignore", "Solution may be inaccurate")
            assert self._problem is not None  # step() formulates before it solves
            self._problem.solve(solver=cp.CLARABEL, ignore_dpp=not self.dpp, **settings)

    def step(self, lin: Linearization) -> Step:
        """Solve the subproblem at ``lin``; a solve that neither ends optimal nor optimal
        inaccurate (AlmostSolved, which the SCA accepts and verifies), or raises, is tried
        once more with twice Clarabel's iteration limit (``Step.recovery`` says so).
        ``solve_s``: the solver call of ``Problem.solve`` as cvxpy times it (Clarabel's
        setup and solve) [s]; ``build_s``:
        everything else, i.e. the formulation, cvxpy's checks and compile, and the unpacking
        of the solution [s]."""
        tb = time.perf_counter()
        N = lin.q_l.shape[0] - 1
        point = point_data(self.sc, self.technique, lin, self.no_fly)
        if self.dpp and self._problem is not None and N == self._N:
            assert self._data is not None and self._vars is not None  # set with _problem
            self._data.refill(point)
        else:
            self._data = _Data(point, self.dpp)
            self._problem, self._vars = formulate(
                self.sc, self.technique, self.Q, N, self._data, self.no_fly
            )
            self._N = N
        formulate_s = time.perf_counter() - tb
        ts = time.perf_counter()
        recovery, first_ipm, error = "", 0, None
        try:
            self._solve(problems.CLARABEL_SETTINGS)
        except cp.SolverError as e:  # cvxpy raises for Clarabel's InsufficientProgress etc.
            error = e
        if error is not None or self._problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            # recovery: once more with twice Clarabel's iteration limit
            settings = dict(problems.CLARABEL_SETTINGS)
            max_iter = problems.RECOVERY_MAX_ITER_FACTOR * int(
                settings.get("max_iter", clarabel.DefaultSettings().max_iter)
            )
            settings["max_iter"] = max_iter
            recovery = f"solved again with max_iter {max_iter}"
            if error is None:
                first_ipm = int(self._problem.solver_stats.num_iters or 0)
            try:
                self._solve(settings)
            except cp.SolverError as e:
                return Step(
                    {},
                    float("nan"),
                    f"SolverError: {e}".splitlines()[0],
                    formulate_s,
                    time.perf_counter() - ts,
                    first_ipm,
                    recovery,
                )
        total = time.perf_counter() - ts
        # the solver call as cvxpy times it (Clarabel's setup and solve, and the interface);
        # everything else of Problem.solve (checks, compile, unpacking) is cvxpy's build
        solve_s = min(
            float(
                getattr(self._problem, "_solve_time", None)
                or self._problem.solver_stats.solve_time
                or 0.0
            ),
            total,
        )
        build_s = formulate_s + total - solve_s
        status = _STATUS.get(self._problem.status, str(self._problem.status))
        ipm = first_ipm + int(self._problem.solver_stats.num_iters or 0)
        if self._problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return Step({}, float("nan"), status, build_s, solve_s, ipm, recovery)
        values = {
            k: None if x is None else np.asarray(x.value, float) for k, x in self._vars.items()
        }  # tau of matching: the expression's value
        if values["eta"] is not None:
            assert values["tau"] is not None  # matching's tau is the expression sum_w eta
            values["eta"] = values["eta"].reshape(N, -1, values["tau"].shape[1])
        return Step(values, float(self._problem.value), status, build_s, solve_s, ipm, recovery)
