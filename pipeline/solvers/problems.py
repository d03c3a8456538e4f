"""Convex subproblems of Algorithm 1 in conic form for Clarabel: (P5) general IRS usage,
(P7) IRS matching and the no-IRS benchmark (P5 with p_I = 0, no u variables).

Each SCA iteration solves the problem of (P3)/(P5) with the three first-order lower bounds
A-tilde, Y-tilde, R-tilde taken at the current point.  We assemble Clarabel's standard form

    min c'x   s.t.  s = b - A x  in  K = {0} x R+ x SOC(3)... x SOC(4)... x POW(1/3)...

directly with numpy/scipy.sparse: the structure is identical across iterations and building
it costs milliseconds, where a cvxpy compile costs far more (measured in
solvers/cvxpy_problems.py, the readable formulation of the same problems, ``solver.backend =
"cvxpy"``).  Both backends return a :class:`Step`; tests/solvers/test_backends.py checks that
their SCA iterates agree.

Every constraint of (P5)/(P7) is written exactly; nothing is dropped or loosened.  Each row
is needed, or implied by the others and then said so here, with the argument.  Redundant sign
rows that are active together with a cone wherever eta -> 0 made Clarabel stall (70-118
interior-point iterations per solve and AlmostSolved on the default scenario's matching
cases), so those are not written:
  q[1] = q_0, q[N+1] = q_F                                   zero cone
  D_n <= Delta_max, D_n <= V_max T_n                           nonnegative
  sum_k tau_nk <= T_n                                          nonnegative
  tau >= 0  (general, no IRS; implied, see below)              nonnegative
  Q_k + chi <= sum_n A-tilde_nk (sum over n, w for matching)   nonnegative
  ||q[n+1] - q[n]|| <= D_n                                     SOC(3)
  ||[q[n], H_A] - [q_Iw, H_I]|| <= u_nw, same for v_nk          SOC(4)
  D_n^2 / T_n <= t1_n                                          rotated SOC(3)
  A_nk^2 / tau_nk <= R-tilde_nk(u, v)  (eta, A_nwk: matching)  rotated SOC(3)
  T_n^4 / y_n^2 <= Y-tilde_n  as  T_n^2 <= y_n w_n, w_n^2 <= Y-tilde_n    rotated SOC(3) x 2
  D_n^3 / T_n^2 <= t2_n  as  t2^(1/3) T^(2/3) >= |D|          power cone (1/3)
Implied rows:
  tau >= 0 (eq. (43), (59)): the rotated cone x z >= ||v||^2 is the SOC (x + z, x - z, 2v),
    whose first component bounds the second, |x - z| <= x + z, i.e. x >= 0 and z >= 0; with
    x = tau_nk (general, no IRS) it is tau_nk >= 0.  Written anyway: without it, Clarabel's
    tau of a straight-line case (Q = 2 Mbit, where tau -> 0 on most segments) moved with the
    solver's tolerance (1e-8 -> 5e-9) by enough to change the delivered data by 3e-3 Mbit,
    above the 2e-3 Mbit that ``diff --profile physical`` allows across machines; with it, by
    less (measured on tests/reference/study.toml); dropping it gained no speed.
  eta >= 0 ((P7) eq. (72)): the same argument with x = eta_nwk.  Not written.
  tau_nk >= sum_w eta_nwk and the variable tau itself (matching, (P7) eq. (72)): tau enters
    (P7) only through sum_k tau_nk <= T_n, tau_nk >= sum_w eta_nwk and the objective term
    P_c tau_nk with P_c >= 0.  Lowering any tau_nk to sum_w eta_nwk keeps both constraints
    and does not raise the objective, so some optimum has tau_nk = sum_w eta_nwk (every
    optimum when P_c > 0): we substitute it, and the matching program has no tau variable;
    ``Step.values["tau"]`` is sum_w eta.
with objective  sum_n P_c sum_k tau_nk (matching: sum_w,k eta_nwk) + P_0 (T_n + delta_b t1_n)
+ delta_p t2_n + P_i y_n.
Units: q, D, u, v [m]; T, tau, eta, y, w [s]; A [sqrt(Mbit)]; rates [Mbit/s]; energy [J].
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from pipeline.model.power import delta_b, delta_p
from pipeline.study.outcomes import SOLVED_STATUSES

#: Clarabel settings that differ from its defaults (tolerances 1e-8), read by both backends
#: (:class:`ConicSolver` and solvers/cvxpy_problems.py); empty in the pipeline.  The backend
#: parity test tightens the tolerances here for both alike.
CLARABEL_SETTINGS: dict = {}


@dataclass
class Linearization:
    """The SCA point l of (P3): values at which the lower bounds are taken (the paper's
    superscript (l); ``_l`` here, so they never clash with the scenario's q_0 and v_0).

    ``A_l`` [N,K] or [N,W,K] [sqrt(Mbit)]; ``y_l`` [N] [s]; ``q_l`` [(N+1) x 2] [m]; ``R_l``
    rates at (u_l, v_l) [Mbit/s] with gradients ``dR_dv`` (same shape as R_l) and ``dR_du``
    ([N,K,W] general, [N,W,K] matching); ``u_l`` [N,W], ``v_l`` [N,K] distances [m].
    """

    A_l: np.ndarray
    y_l: np.ndarray
    q_l: np.ndarray
    R_l: np.ndarray
    dR_dv: np.ndarray
    dR_du: np.ndarray | None
    u_l: np.ndarray | None
    v_l: np.ndarray


class _Vars:
    def __init__(self):
        self.n = 0

    def add(self, *shape):
        size = int(np.prod(shape))
        idx = np.arange(self.n, self.n + size).reshape(shape)
        self.n += size
        return idx


class _Rows:
    """Collects rows of s = b - A x, one cone block at a time, in cone order."""

    def __init__(self):
        self.m = 0
        self.r, self.c, self.v, self.b = [], [], [], []
        self.cones = []

    def block(self, comps, count: int, cone):
        """Add ``count`` cones of dimension len(comps); component j of cone i is the affine
        expression const_j[i] + sum coef[i] x[col[i]] given as comps[j] = (const, [(col, coef)])."""
        d = len(comps)
        base = self.m + np.arange(count) * d
        for j, (const, terms) in enumerate(comps):
            rows = base + j
            self.b.append((rows, np.broadcast_to(np.asarray(const, float), (count,))))
            for col, coef in terms:
                col = np.asarray(col)
                # a 2-D column block [count, J] adds J terms to every row of the block
                shape = col.shape if col.ndim == 2 else (count,)
                self.r.append(np.repeat(rows, shape[1]) if col.ndim == 2 else rows)
                self.c.append(np.broadcast_to(col, shape).ravel())
                self.v.append(-np.broadcast_to(np.asarray(coef, float), shape).ravel())
        self.m += d * count
        if cone == "zero":
            self.cones.append(clarabel.ZeroConeT(d * count))
        elif cone == "nonneg":
            self.cones.append(clarabel.NonnegativeConeT(d * count))
        elif cone == "soc":
            self.cones.extend([clarabel.SecondOrderConeT(d)] * count)
        elif cone == "pow":
            self.cones.extend([clarabel.PowerConeT(1.0 / 3.0)] * count)

    def rotated(self, x, z, terms_v, count):
        """x z >= ||v||^2, x, z >= 0 as SOC (x + z, x - z, 2v); x, z, v given as (const, terms)."""
        (cx, tx), (cz, tz), (cv, tv) = x, z, terms_v
        self.block(
            [
                (np.asarray(cx) + np.asarray(cz), tx + tz),
                (np.asarray(cx) - np.asarray(cz), tx + [(c, -np.asarray(k)) for c, k in tz]),
                (2.0 * np.asarray(cv), [(c, 2.0 * np.asarray(k)) for c, k in tv]),
            ],
            count,
            "soc",
        )

    def matrices(self, nvar):
        r = np.concatenate([x.ravel() for x in self.r])
        c = np.concatenate(self.c)
        v = np.concatenate(self.v)
        A = sp.csc_matrix((v, (r, c)), shape=(self.m, nvar))
        b = np.zeros(self.m)
        for rows, vals in self.b:
            b[rows] += vals
        return A, b


@dataclass
class Subproblem:
    """An assembled conic program and the variable index maps to read its solution."""

    P: sp.csc_matrix
    c: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    cones: list
    idx: dict


def build(sc, technique: str, Q_mbit, lin: Linearization) -> Subproblem:
    """Assemble the convex subproblem of iteration l (P3 generalised to P5 / P7)."""
    q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
    q_U = np.asarray(sc.q_U, float)
    Nq = lin.q_l.shape[0]
    N, K, W = Nq - 1, q_U.shape[0], q_I.shape[0]
    matching = technique == "matching"
    use_u = technique != "no_irs" and W > 0
    X = _Vars()
    iq = X.add(Nq, 2)
    iT = X.add(N)
    # matching: tau_nk = sum_w eta_nwk is substituted (module docstring), no tau variable
    itau = None if matching else X.add(N, K)
    ieta = X.add(N, W, K) if matching else None
    iA = X.add(N, W, K) if matching else X.add(N, K)
    iy = X.add(N)
    iu = X.add(N, W) if use_u else None
    iv = X.add(N, K)
    iD = X.add(N)
    it1 = X.add(N)
    it2 = X.add(N)
    iw = X.add(N)
    rows = _Rows()
    one = np.ones(N)

    # (P3) eq. (41), (P5) eq. (57): q[1] = q_0, q[N+1] = q_F
    rows.block(
        [
            (
                -np.array([sc.q_0[0], sc.q_0[1], sc.q_F[0], sc.q_F[1]]),
                [(np.array([iq[0, 0], iq[0, 1], iq[-1, 0], iq[-1, 1]]), 1.0)],
            )
        ],
        4,
        "zero",
    )
    # (P3) eqs. (42)-(43), (P5) eqs. (58)-(59): D_n <= Delta_max ; D_n <= V_max T_n ;
    # sum_k tau_nk <= T_n  (matching, (P7) eq. (72) with tau = sum_w eta substituted:
    # sum_k sum_w eta_nwk <= T_n).  eta >= 0 is implied by the rate cones below and not
    # written; tau >= 0 is implied too but written (module docstring).
    rows.block([(sc.Delta_max, [(iD, -1.0)])], N, "nonneg")
    rows.block([(0.0, [(iT, sc.V_max), (iD, -1.0)])], N, "nonneg")
    if matching:
        assert ieta is not None
        carrier = ieta.reshape(N, W * K)
    else:
        assert itau is not None
        carrier = itau
    rows.block(
        [(0.0, [(iT, 1.0)] + [(carrier[:, j], -1.0) for j in range(carrier.shape[1])])], N, "nonneg"
    )
    if not matching:  # tau >= 0: implied by the rate cone, kept for accuracy (docstring)
        assert itau is not None
        rows.block([(0.0, [(itau.ravel(), 1.0)])], N * K, "nonneg")
    # (P3) eq. (45) with A-tilde of eq. (47), (P5) eq. (61) linearized:
    # Q_k <= sum A-tilde = sum (2 A_l A - A_l^2)
    Q = np.asarray(Q_mbit, float)
    A_l = lin.A_l
    if matching:
        cols = iA.transpose(2, 0, 1).reshape(K, -1)
        coef = (2.0 * A_l).transpose(2, 0, 1).reshape(K, -1)
        const = -Q - (A_l**2).sum(axis=(0, 1))
    else:
        cols = iA.T
        coef = (2.0 * A_l).T
        const = -Q - (A_l**2).sum(axis=0)
    rows.block([(const, [(cols, coef)])], K, "nonneg")

    # ||q[n+1] - q[n]|| <= D_n  (Delta_n of eqs. (42), (58))
    rows.block(
        [
            (0.0, [(iD, 1.0)]),
            (0.0, [(iq[1:, 0], 1.0), (iq[:-1, 0], -1.0)]),
            (0.0, [(iq[1:, 1], 1.0), (iq[:-1, 1], -1.0)]),
        ],
        N,
        "soc",
    )
    # (P3) eq. (44), (P5) eq. (60): d_{I_w,n} <= u_nw ; d_{U_k,n} <= v_nk  (channel of
    # segment n at q[n], eqs. (36)-(37))
    if use_u:
        assert iu is not None
        qw = np.repeat(iq[:-1][:, None, :], W, axis=1)  # [N,W,2]
        rows.block(
            [
                (0.0, [(iu.ravel(), 1.0)]),
                (-np.tile(q_I[:, 0], N), [(qw[..., 0].ravel(), 1.0)]),
                (-np.tile(q_I[:, 1], N), [(qw[..., 1].ravel(), 1.0)]),
                (np.full(N * W, sc.H_A - sc.H_I), []),
            ],
            N * W,
            "soc",
        )
    qk = np.repeat(iq[:-1][:, None, :], K, axis=1)
    rows.block(
        [
            (0.0, [(iv.ravel(), 1.0)]),
            (-np.tile(q_U[:, 0], N), [(qk[..., 0].ravel(), 1.0)]),
            (-np.tile(q_U[:, 1], N), [(qk[..., 1].ravel(), 1.0)]),
            (np.full(N * K, sc.H_A - sc.H_U), []),
        ],
        N * K,
        "soc",
    )
    # D^2 / T <= t1  (the delta_b term of the objective of (P2), (P3), (P5))
    rows.rotated((0.0, [(it1, one)]), (0.0, [(iT, one)]), (0.0, [(iD, one)]), N)
    # (P3) eq. (45) with R-tilde of eq. (49), (P5) eq. (62) linearized:
    # A^2 / tau <= R-tilde = R_l + dR/dv (v - v_l) + sum_w dR/du_w (u_w - u_l,w)
    if matching:
        # matching needs an IRS (W > 0, checked at load), so u and its linearization exist
        assert ieta is not None and iu is not None
        assert lin.u_l is not None and lin.dR_du is not None
        vcol = np.repeat(iv[:, None, :], W, axis=1)  # [N,W,K]
        ucol = np.repeat(iu[:, :, None], K, axis=2)
        vv_l = np.repeat(lin.v_l[:, None, :], W, axis=1)
        uu_l = np.repeat(lin.u_l[:, :, None], K, axis=2)
        constR = lin.R_l - lin.dR_dv * vv_l - lin.dR_du * uu_l
        termsR = [(vcol.ravel(), lin.dR_dv.ravel()), (ucol.ravel(), lin.dR_du.ravel())]
        rows.rotated(
            (0.0, [(ieta.ravel(), np.ones(N * W * K))]),
            (constR.ravel(), termsR),
            (0.0, [(iA.ravel(), np.ones(N * W * K))]),
            N * W * K,
        )
    else:
        assert itau is not None
        constR = lin.R_l - lin.dR_dv * lin.v_l
        termsR = [(iv.ravel(), lin.dR_dv.ravel())]
        if use_u:
            assert iu is not None and lin.u_l is not None and lin.dR_du is not None
            constR = constR - np.einsum("nkw,nw->nk", lin.dR_du, lin.u_l)
            for w in range(W):
                termsR.append(
                    (np.repeat(iu[:, w : w + 1], K, axis=1).ravel(), lin.dR_du[:, :, w].ravel())
                )
        rows.rotated(
            (0.0, [(itau.ravel(), np.ones(N * K))]),
            (constR.ravel(), termsR),
            (0.0, [(iA.ravel(), np.ones(N * K))]),
            N * K,
        )
    # (P3) eq. (46) with Y-tilde of eq. (48), (P5) eq. (63) linearized:
    # T^2 <= y w  and  w^2 <= Y-tilde,
    # Y-tilde = y_l^2 + 2 y_l (y - y_l) - ||dq_l||^2 / v_0^2 + (2 / v_0^2) dq_l'(q[n+1] - q[n])
    rows.rotated((0.0, [(iy, one)]), (0.0, [(iw, one)]), (0.0, [(iT, one)]), N)
    dq_l = np.diff(lin.q_l, axis=0)
    k2 = 2.0 / sc.v_0**2
    constY = -(lin.y_l**2) - (dq_l**2).sum(axis=1) / sc.v_0**2
    termsY = [
        (iy, 2.0 * lin.y_l),
        (iq[1:, 0], k2 * dq_l[:, 0]),
        (iq[:-1, 0], -k2 * dq_l[:, 0]),
        (iq[1:, 1], k2 * dq_l[:, 1]),
        (iq[:-1, 1], -k2 * dq_l[:, 1]),
    ]
    rows.rotated((constY, termsY), (np.ones(N), []), (0.0, [(iw, one)]), N)
    # D^3 / T^2 <= t2 : (t2, T, D) in POW(1/3)  (the delta_p term of the objective)
    rows.block([(0.0, [(it2, 1.0)]), (0.0, [(iT, 1.0)]), (0.0, [(iD, 1.0)])], N, "pow")

    c = np.zeros(X.n)
    c[carrier.ravel()] = sc.P_c
    c[iT] = sc.P_0
    c[it1] = sc.P_0 * delta_b(sc)
    c[it2] = delta_p(sc)
    c[iy] = sc.P_i
    A, b = rows.matrices(X.n)
    idx = {"q": iq, "T": iT, "tau": itau, "eta": ieta, "A": iA, "y": iy}
    return Subproblem(sp.csc_matrix((X.n, X.n)), c, A, b, rows.cones, idx)


def values_of(sub: Subproblem, x: np.ndarray) -> dict:
    """The primal values q, T, tau, eta of the solution ``x`` of ``sub``; in matching, tau is
    sum_w eta (substituted, module docstring)."""
    values = {k: (None if sub.idx[k] is None else x[sub.idx[k]]) for k in ("q", "T", "tau", "eta")}
    if values["tau"] is None:
        assert values["eta"] is not None  # tau is substituted only in matching, which has eta
        values["tau"] = values["eta"].sum(axis=1)
    return values


@dataclass
class Step:
    """One solved SCA subproblem, as either backend returns it: the primal values ``q``
    [(N+1) x 2] [m], ``T`` [N] [s], ``tau`` [N x K] [s], ``eta`` [N x W x K] [s] or None; the
    subproblem's optimal value [J]; the conic solver's status (Clarabel's names, e.g.
    "Solved"); the time to build/compile the problem and the time spent solving it [s]; the
    interior-point iterations [-] and the recovery taken (:class:`ConicSolver`; "": none)."""

    values: dict
    objective_j: float
    status: str
    build_s: float
    solve_s: float
    ipm_iterations: int = 0
    recovery: str = ""


class DirectBackend:
    """``solver.backend = "direct"``: :func:`build` then :class:`ConicSolver`, per iteration."""

    def __init__(self, sc, technique: str, Q_mbit):
        self.sc, self.technique, self.Q = sc, technique, Q_mbit
        self.conic = ConicSolver()

    def step(self, lin: Linearization) -> Step:
        tb = time.perf_counter()
        sub = build(self.sc, self.technique, self.Q, lin)
        build_s = time.perf_counter() - tb
        out = self.conic.solve(sub)
        if out.status not in SOLVED_STATUSES:
            return Step(
                {}, float("nan"), out.status, build_s, out.solve_s, out.ipm_iterations, out.recovery
            )
        assert out.x is not None  # ConicSolver returns x for every solved status
        return Step(
            values_of(sub, out.x),
            out.objective_j,
            out.status,
            build_s,
            out.solve_s,
            out.ipm_iterations,
            out.recovery,
        )


@dataclass
class Solved:
    """What :meth:`ConicSolver.solve` returns: the primal solution ``x`` (None unless
    solved or almost), the objective [J], Clarabel's status of the solve kept, the wall time
    of all Clarabel calls [s], their interior-point iterations [-] and the recovery that was
    needed ("" when the first attempt was Solved)."""

    x: np.ndarray | None
    objective_j: float
    status: str
    solve_s: float
    ipm_iterations: int
    recovery: str


#: how much Clarabel's iteration limit grows in the last recovery step [-]
RECOVERY_MAX_ITER_FACTOR = 2


def _settings(**overrides):
    """Clarabel's settings of the pipeline: its defaults, quiet, with
    :data:`CLARABEL_SETTINGS` and ``overrides`` applied."""
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, value in {**CLARABEL_SETTINGS, **overrides}.items():
        setattr(settings, key, value)
    return settings


class ConicSolver:
    """Clarabel across SCA iterations.  The subproblems of one SCA run share their sparsity
    pattern, so after the first iteration the solver's data are updated in place
    (``DefaultSolver.update``), which keeps the symbolic KKT factorization and costs ~10 ms
    instead of ~60 ms for a new solver at N = 328.  A changed pattern gets a new solver.

    **Recovery.**  A solve whose status is not ``Solved`` is retried, in this order, until
    one is: (1) a fresh solver (an updated solver keeps the equilibration of its first
    problem, which may no longer suit the data); (2) a fresh solver on the problem with its
    objective rescaled to unit max-norm (the same minimizer; the value is scaled back) and
    :data:`RECOVERY_MAX_ITER_FACTOR` times Clarabel's iteration limit.  The best attempt is
    kept (Solved, else AlmostSolved, else the last), and ``recovery`` names the steps taken,
    so the archive says what happened; the SCA verifies the result like any other."""

    def __init__(self):
        self.settings = _settings()
        self._solver = None
        self._pattern = None

    def _fresh(self, sub: Subproblem, c, settings):
        self._solver = clarabel.DefaultSolver(sub.P, c, sub.A, sub.b, sub.cones, settings)
        return self._solver.solve()

    def solve(self, sub: Subproblem) -> Solved:
        """Solve ``sub``, with the recovery of the class docstring.  The time is the wall
        time of the Clarabel calls (setup or data update, and solve), measured here:
        Clarabel's own ``solve_time`` after an update is not comparable."""
        t0 = time.perf_counter()
        pattern = (sub.A.shape, sub.A.indptr.tobytes(), sub.A.indices.tobytes())
        attempts = []  # (name, solution, objective scale)
        if self._solver is not None and pattern == self._pattern:
            self._solver.update(q=sub.c, A=sub.A, b=sub.b)
            attempts.append(("", self._solver.solve(), 1.0))
        if not attempts or str(attempts[-1][1].status) != "Solved":
            attempts.append(
                ("fresh solver" if attempts else "", self._fresh(sub, sub.c, self.settings), 1.0)
            )
            self._pattern = pattern
        if str(attempts[-1][1].status) != "Solved":
            scale = float(np.abs(sub.c).max(initial=0.0)) or 1.0
            settings = _settings(max_iter=RECOVERY_MAX_ITER_FACTOR * self.settings.max_iter)
            attempts.append(
                (
                    f"rescaled objective, max_iter {settings.max_iter}",
                    self._fresh(sub, sub.c / scale, settings),
                    scale,
                )
            )
            self._solver = None  # the next iteration starts with the default settings
        rank = {"Solved": 0, "AlmostSolved": 1}
        best = min(
            range(len(attempts)), key=lambda i: (rank.get(str(attempts[i][1].status), 2), -i)
        )
        _, sol, scale = attempts[best]
        recovery = ", ".join(a[0] for a in attempts[1:])  # the steps taken
        if recovery and best < len(attempts) - 1:
            recovery += f" (kept: {attempts[best][0] or 'the first attempt'})"
        status = str(sol.status)
        ipm = int(sum(int(a[1].iterations) for a in attempts))
        x = np.asarray(sol.x) if status in SOLVED_STATUSES else None
        return Solved(
            x, float(sol.obj_val) * scale, status, time.perf_counter() - t0, ipm, recovery
        )
