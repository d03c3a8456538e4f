"""Data a plan really delivers under instantaneous channels: the delivery verifier.

Every technique plans with the closed-form expected rate R-hat (eqs. (19)-(20), (55)-(56)) at
the fixed average elevation angles (p_U, p_I of eq. (6) at theta_U, theta_I).  R-hat is an
upper bound (Jensen, eq. (16)), and the LoS probability depends on where the UAV is.  This
module flies a stored plan -- q [(N+1) x 2], T, tau [N x K] and eta [N x W x K] -- F times
through random channels and returns the data delivered to each UE in each flight [Mbit].

The link sets are those the closed form counts (:func:`pipeline.model.rate.delivered_mbit`,
:func:`pipeline.model.rate.carrier_technique`):

* ``general``: during tau_nk UE k is served by the direct link and all W IRSs;
* ``matching``, ``low_complexity``: during eta_nwk by the direct link and IRS w;
* ``no_irs`` (and low complexity without IRSs): by the direct link only.

Segment n uses the channel at q[n] (docs/design.md section 2).  Per flight and segment:

* small-scale fading (eqs. (4)-(5)) drawn anew per segment, with the optimal phases of eq.
  (13), so |h| = s_U |h_U| + sum_w s_I,w C_w (eq. (17); nu_i = 0: a blocked UAV link carries
  nothing; the IRS-UE links are LoS, Sec. II-A).  |h_U| per segment and UE is drawn with
  :func:`pipeline.model.montecarlo.rician_amplitude`.  C_w = scale * sum_m |g_I,m| |g_wk,m| is
  a sum of M products whose distribution does not depend on the position (the scale is the
  path loss): :func:`c_pool` draws :data:`POOL_DRAWS` exact sums once with the same simulator,
  and each segment, IRS and UE takes one of them at random.  (A fresh draw per segment would
  be N W K M = 2e6 amplitudes per flight, 2e9 for F = 1000.)  The relative spread of C is
  about 1 % at M = 500, so this resampling changes nothing the LoS states do not dwarf; the
  UAV-IRS elements shared by the UEs of one segment are drawn independently for each UE.
* LoS states of the UAV-UE link (per UE) and of the UAV-IRS link (per IRS, shared by every UE
  it serves), from ``los``: ``fixed`` (the closed form's p_U, p_I) or ``geometric`` (p(theta)
  of eq. (6) from q[n] and the heights, :func:`pipeline.model.montecarlo.geometric_los`);
  ``blockage``: ``independent`` (drawn anew per segment) or ``static`` (one uniform per flight,
  link and cell of the square grid of side ``blockage_cell_m`` containing q[n]; a link is LoS
  where that uniform is below p, so segments in one cell share the state exactly when p is
  fixed, and up to the change of p(theta) within the cell when it is geometric).

The instantaneous rate is R = B log2(1 + P_c |h|^2 / (B sigma^2)) [bit/s] (eq. (10)).
Flights are simulated in blocks of :data:`FLIGHT_BLOCK`; block b draws from child b of
``SeedSequence(seed)`` (the C pool from the child after the last block ever needed:
``SeedSequence(seed).spawn`` key :data:`POOL_KEY`), so a seed gives the same flights on every
run, and the first F flights of a larger F are the same flights.

Pure numpy; a *scenario* argument is any object with the attributes of
:class:`pipeline.study.schema.Scenario`.  The cost at the paper's scale is in :func:`verify_plan`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.channel import distances, link_gains, noise_power_w
from pipeline.model.montecarlo import geometric_los, rician_amplitude
from pipeline.model.rate import carrier_technique, delivered_mbit

#: the LoS models and blockage models a verification can use
LOS_MODELS = ("fixed", "geometric")
BLOCKAGE_MODELS = ("independent", "static")

#: flights simulated per block [-]: bounds the memory (a block at N = 328, K = 3, W = 4 holds
#: 100 x 328 x 4 x 3 floats per array, 3 MB) and fixes which random numbers a flight uses
FLIGHT_BLOCK = 100

#: exact sums C / scale = sum_m |g_I,m| |g_wk,m| drawn for the pool [-]: 8192 x 500 x 2
#: amplitudes take about 2 s once per process; the mean of the pool is within 1e-4 relative
#: of M mu(kappa_I) mu(kappa) at M = 500 (spread 1 %, so 1 % / sqrt(8192))
POOL_DRAWS = 8192
#: SeedSequence spawn key of the pool's generator (far above any block index)
POOL_KEY = 2**31

#: delivered >= Q counts as met down to this relative shortfall [-]: a plan meets its Q only
#: to the solver's feasibility tolerance (solvers/feasibility.py accepts 1e-6 of Q), so a flight
#: delivering exactly the plan must count as meeting it
MET_RTOL = 1e-6

#: z of a two-sided 95 % interval, for the standard error of the 5th percentile
_Z95 = 1.959963984540054


@dataclass(frozen=True)
class Delivery:
    """Delivered data of one plan over F flights, per UE k.

    ``delivered_mbit`` [F x K] data delivered in each flight [Mbit]; ``planned_mbit`` [K] the
    closed-form plan sum tau R-hat (eqs. (53)/(73)) [Mbit]; ``Q_mbit`` [K] the data constraint
    [Mbit]; the statistics below [K] come from ``delivered_mbit``.
    """

    delivered_mbit: np.ndarray
    planned_mbit: np.ndarray
    Q_mbit: np.ndarray

    @property
    def flights(self) -> int:
        return int(self.delivered_mbit.shape[0])

    @property
    def mean_mbit(self) -> np.ndarray:
        """Mean delivered data [Mbit]."""
        return self.delivered_mbit.mean(axis=0)

    @property
    def mean_se_mbit(self) -> np.ndarray:
        """Monte Carlo standard error of the mean [Mbit]."""
        return self.delivered_mbit.std(axis=0, ddof=1) / np.sqrt(self.flights)

    @property
    def p5_mbit(self) -> np.ndarray:
        """5th percentile of the delivered data [Mbit]."""
        return np.quantile(self.delivered_mbit, 0.05, axis=0)

    @property
    def p5_se_mbit(self) -> np.ndarray:
        """Standard error of the 5th percentile [Mbit], distribution-free: the order statistics
        F p -+ z sqrt(F p (1-p)) bound a 95 % interval for it (binomial count of flights below
        the percentile), and that interval's half-width over z is the standard error."""
        F, p = self.flights, 0.05
        half = _Z95 * np.sqrt(F * p * (1.0 - p))
        srt = np.sort(self.delivered_mbit, axis=0)
        lo = srt[max(int(np.floor(F * p - half)), 0)]
        hi = srt[min(int(np.ceil(F * p + half)), F - 1)]
        return (hi - lo) / (2.0 * _Z95)

    @property
    def met(self) -> np.ndarray:
        """[F x K] whether flight f delivered at least Q_k (within :data:`MET_RTOL`)."""
        return self.delivered_mbit >= self.Q_mbit * (1.0 - MET_RTOL)

    @property
    def p_met(self) -> np.ndarray:
        """P(delivered >= Q) per UE [-]."""
        return self.met.mean(axis=0)

    @property
    def p_met_se(self) -> np.ndarray:
        """Binomial standard error of :attr:`p_met` [-]."""
        p = self.p_met
        return np.sqrt(p * (1.0 - p) / self.flights)

    @property
    def p_all_met(self) -> float:
        """P(every UE receives at least its Q in the same flight) [-]."""
        return float(self.met.all(axis=1).mean())


def link_sets(technique: str, tau, eta, W: int):
    """The closed form's carriers: time X [N x S x K] [s] and the IRSs of each link set,
    mask [S x W] (bool).  ``technique`` as archived; see the module docstring."""
    t = carrier_technique(technique, eta)
    tau = np.asarray(tau, float)
    if t in ("matching", "low_complexity"):
        return np.asarray(eta, float), np.eye(W, dtype=bool)
    mask = np.ones((1, W), bool) if t == "general" else np.zeros((1, W), bool)
    return tau[:, None, :], mask


_POOLS: dict = {}


def c_pool(M: int, kappa_I: float, kappa: float, seed: int) -> np.ndarray:
    """:data:`POOL_DRAWS` exact draws of sum_{m=1}^M |g_I,m| |g_wk,m| [-], the unit-path-loss
    cascaded amplitude of one IRS under its optimal phases (eqs. (4)-(5), (13), (17)), made
    with :func:`pipeline.model.montecarlo.rician_amplitude`; cached per process."""
    key = (int(M), float(kappa_I), float(kappa), int(seed))
    if key not in _POOLS:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(POOL_KEY,)))
        out = np.empty(POOL_DRAWS)
        step = max(1, 2**22 // max(int(M), 1))  # bound one array at 4 M amplitudes (32 MB)
        for i in range(0, POOL_DRAWS, step):
            n = min(step, POOL_DRAWS - i)
            g_I = rician_amplitude(kappa_I, (n, int(M)), rng)
            g_wk = rician_amplitude(kappa, (n, int(M)), rng)
            out[i : i + n] = np.einsum("dm,dm->d", g_I, g_wk)
        _POOLS[key] = out
    return _POOLS[key]


def _cells(q: np.ndarray, cell_m: float) -> np.ndarray:
    """Index [N] of the square cell of side ``cell_m`` [m] that contains each q[n].  The cell
    coordinates stay floats: an integer cast would overflow for a small cell and merge
    every segment into one cell."""
    ij = np.floor(q / cell_m)
    if not np.all(np.isfinite(ij)):
        raise ValueError(
            f"blockage_cell_m = {cell_m!r} is too small for positions up to {np.max(np.abs(q)):g} m"
        )
    return np.unique(ij, axis=0, return_inverse=True)[1].reshape(-1)


def los_probabilities(sc, qn: np.ndarray, los: str):
    """p_U [N x K] and p_I [N x W] [-] at the segment positions ``qn`` [N x 2] [m]:
    ``fixed``, the closed form's values at theta_U, theta_I; ``geometric``, eq. (6) at the
    elevation of each link from q[n]."""
    N, K, W = qn.shape[0], len(sc.q_U), len(sc.q_I)
    if los == "fixed":
        g = link_gains(sc)
        return np.broadcast_to(g.p_U, (N, K)), np.broadcast_to(g.p_I, (N, W))
    if los == "geometric":
        p_U = np.empty((N, K))
        p_I = np.zeros((N, W))
        for k in range(K):
            p_U[:, k], p_I_k = geometric_los(sc, qn, k)
            if W:
                p_I = p_I_k
        return p_U, p_I
    raise ValueError(f"los must be one of {', '.join(LOS_MODELS)}, got {los!r}")


def verify_plan(
    sc,
    technique: str,
    q,
    tau,
    eta,
    Q_mbit,
    flights: int = 1000,
    los: str = "fixed",
    blockage: str = "independent",
    blockage_cell_m: float = 10.0,
    seed: int = 0,
) -> Delivery:
    """Fly the plan (q [(N+1) x 2] [m], tau [N x K] [s], eta [N x W x K] [s] or None) of
    ``technique`` ``flights`` times through instantaneous channels; returns the
    :class:`Delivery` against ``Q_mbit`` [K] [Mbit].  The models are in the module docstring.

    Cost (N = 328, K = 3, W = 4, F = 1000; measured with ``python -m pipeline bench``): see
    README "Is Q really met?".
    """
    if los not in LOS_MODELS:
        raise ValueError(f"los must be one of {', '.join(LOS_MODELS)}, got {los!r}")
    if blockage not in BLOCKAGE_MODELS:
        raise ValueError(f"blockage must be one of {', '.join(BLOCKAGE_MODELS)}, got {blockage!r}")
    if not (int(flights) >= 2):
        raise ValueError(f"flights must be an integer >= 2, got {flights!r}")
    if blockage == "static" and not (blockage_cell_m > 0):
        raise ValueError(f"blockage_cell_m must be > 0, got {blockage_cell_m!r}")
    q = np.asarray(q, float)
    qn = q[:-1]
    N, K, W = qn.shape[0], len(sc.q_U), len(sc.q_I)
    X, mask = link_sets(technique, tau, eta, W)  # [N, S, K], [S, W]
    use_irs = bool(mask.any())
    planned = delivered_mbit(sc, carrier_technique(technique, eta), q, tau, eta)
    # large-scale amplitudes sqrt(beta_0 d^-alpha) of eqs. (1)-(3)
    q_U = np.asarray(sc.q_U, float)
    a_U = np.sqrt(sc.beta_0 * distances(qn, q_U, sc.H_A, sc.H_U) ** (-sc.alpha_U))  # [N, K]
    if use_irs:
        q_I = np.asarray(sc.q_I, float).reshape(-1, 2)
        d_I = distances(qn, q_I, sc.H_A, sc.H_I)  # [N, W]
        d_wk = distances(q_I, q_U, sc.H_I, sc.H_U)  # [W, K]
        a_I = (
            np.sqrt(sc.beta_0 * d_I ** (-sc.alpha_I))[:, :, None]
            * np.sqrt(sc.beta_0 * d_wk ** (-sc.alpha))[None]
        )  # [N, W, K]
        pool = c_pool(sc.M, sc.kappa_I, sc.kappa, seed)
    p_U, p_I = los_probabilities(sc, qn, los)
    cells = _cells(qn, float(blockage_cell_m)) if blockage == "static" else None
    n_states = (int(cells.max()) + 1 if N else 0) if cells is not None else N
    snr_per_amp2 = sc.P_c / noise_power_w(sc)
    F = int(flights)
    out = np.empty((F, K))
    blocks = np.random.SeedSequence(seed).spawn((F + FLIGHT_BLOCK - 1) // FLIGHT_BLOCK)
    for b, child in enumerate(blocks):
        f0 = b * FLIGHT_BLOCK
        n = min(FLIGHT_BLOCK, F - f0)
        rng = np.random.default_rng(child)
        # uniforms of the LoS states, per segment or per cell, drawn for a full block so that
        # a flight's numbers do not depend on F
        u_U = rng.random((FLIGHT_BLOCK, n_states, K))[:n]
        u_I = rng.random((FLIGHT_BLOCK, n_states, W))[:n]
        if cells is not None:
            u_U, u_I = u_U[:, cells], u_I[:, cells]
        amp_U = (u_U < p_U) * a_U * rician_amplitude(sc.kappa_U, (FLIGHT_BLOCK, N, K), rng)[:n]
        if use_irs:
            C = pool[rng.integers(0, POOL_DRAWS, size=(FLIGHT_BLOCK, N, W, K))[:n]]
            Z = (u_I < p_I)[..., None] * a_I * C  # [n, N, W, K]
            amp = amp_U[:, :, None, :] + np.einsum("fnwk,sw->fnsk", Z, mask.astype(float))
        else:
            amp = np.broadcast_to(amp_U[:, :, None, :], (n, N, mask.shape[0], K))
        R = sc.B * np.log2(1.0 + snr_per_amp2 * amp * amp)  # [n, N, S, K] [bit/s]
        out[f0 : f0 + n] = np.einsum("fnsk,nsk->fk", R, X) / 1e6
    return Delivery(out, np.asarray(planned, float), np.asarray(Q_mbit, float))
