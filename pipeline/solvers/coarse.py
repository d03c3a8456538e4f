"""Coarse-to-fine in N for Algorithm 1 (``solver.coarse_to_fine``; not in the paper).

Most SCA iterations of a case that leaves the straight line are spent walking the path from
the initial point towards its final shape, and each costs a solve at the full N.  With
``solver.coarse_to_fine = f`` > 1 the SCA (solvers/sca.py) first runs on a coarse problem:

1. :func:`coarsen` merges every f consecutive segments of the initial point into one
   (N_c = ceil(N / f) segments; the last merges the N - f (N_c - 1) left over).  The coarse
   problem is the same problem with a per-segment Delta_max_n = s_n Delta_max for a coarse
   segment that merges s_n segments: its path budget is the problem's, N Delta_max.  The
   merged point is feasible for it (sums of lengths and times; the rates, taken at the
   coarse waypoints, are restored per UE by :func:`pipeline.solvers.initial.with_data`).
2. Algorithm 1 runs to convergence on the coarse problem, each iterate verified against the
   coarse problem (``Iterate.coarsening`` = f: these are not plans of the original problem,
   whose segments are at most Delta_max long).
3. :func:`refine_to` splits coarse segment n into s_n equal parts (solvers/refine.resample
   with those edges): every part is at most Delta_max_n / s_n = Delta_max long and no faster
   than V_max, so the point is feasible for the original problem again at exactly the
   problem's N, and its times are raised until every UE has its data at the rates of the
   problem's own waypoints.  It is verified like any iterate (status ``resampled``), and
   Algorithm 1 goes on from it at N with the paper's stopping test.

The result is always an iterate of the problem at N, judged like every other.  Measured
(README, "Speed of the solver"): on the 27 SCA cases of fig7, f = 4 leaves 1-7 exact solves at
N (against 4-27 from the initial point); a prototype of this module, run in one process
against ``coarse_to_fine = 1``, gave 0.43x the summed CPU with f = 4 (energies -9.3e-4 ...
+1.1e-3 of it), 0.65x with f = 2 and 0.36x with f = 8, but energies up to +3.4e-3 there, so
4 is the default.  Against the code before coarse-to-fine and extrapolation, every fig7
energy is lower or within 2.7e-7.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.solvers.initial import Point, with_data
from pipeline.solvers.refine import budget_binds, resample

#: the coarse phase runs only when it has at least this many segments [-]: a choice, not a
#: measured optimum; the problems it leaves out (N < 64) solve in a fraction of a second at
#: N, and the paper's N = 328 gives 82
MIN_SEGMENTS = 16


def sizes(N: int, f: int) -> np.ndarray:
    """How many of the N segments each coarse segment merges [N_c]: f each, the last what is
    left (1 ... f)."""
    N_c = -(-N // f)
    s = np.full(N_c, f, dtype=int)
    s[-1] = N - f * (N_c - 1)
    return s


def applies(sc, p: Point, options) -> bool:
    """Whether a case whose initial point is ``p`` runs a coarse phase under ``options``:
    f > 1, at least :data:`MIN_SEGMENTS` coarse segments, a path budget that does not bind at
    ``p`` already (solvers/refine.budget_binds: with ``solver.N_headroom = 0`` the initial
    path uses all of N Delta_max; measured on the `discretization` study, the coarse phase
    then ended 4 of its 6 such cases above the start at N, by up to 1.7e-3, where it ended
    21 of the other 24 below), and no no-fly zones (``solver.no_fly``: the cvxpy backend's
    restriction keeps every waypoint r_safe = sqrt(r^2 + (Delta_max / 2)^2) from a zone's
    centre, which grows with the coarse segments' length, so the coarse problem would be
    more restricted than the problem and could be infeasible where it is not)."""
    f = int(options.coarse_to_fine)
    return (
        f > 1
        and -(-p.T.size // f) >= MIN_SEGMENTS
        and not options.no_fly
        and not budget_binds(p.q, sc.Delta_max)
    )


def coarsen(sc, technique: str, p: Point, f: int, Q_mbit, gains):
    """The point ``p`` on ceil(N / f) merged segments (:func:`sizes`) and the coarse
    scenario: ``sc`` with ``Delta_max`` per coarse segment, s_n Delta_max [m] [N_c].

    q_c is every f-th waypoint of q (and q_F), and T, tau, eta are the sums over the merged
    segments, so Delta_c <= s_n Delta_max and Delta_c <= V_max T_c (triangle inequality),
    and the TDMA and matching sums hold; the data, now at the rates of the coarse
    waypoints, is restored per UE (eq. (28)/(73)).  Returns (coarse scenario, point)."""
    s = sizes(p.T.size, f)
    at = np.concatenate([[0], np.cumsum(s)])
    merge = lambda a: np.add.reduceat(np.asarray(a, float), at[:-1], axis=0)  # noqa: E731
    sc_c = dataclasses.replace(sc, Delta_max=s * float(sc.Delta_max))
    p_c = Point(
        np.asarray(p.q, float)[at],
        merge(p.T),
        merge(p.tau),
        None if p.eta is None else merge(p.eta),
    )
    return sc_c, with_data(sc_c, technique, p_c, Q_mbit, gains)


def refine_to(sc, technique: str, p_c: Point, f: int, N: int, Q_mbit, gains) -> Point:
    """The coarse point ``p_c`` back on the problem's N segments: coarse segment n split
    into s_n equal parts (:func:`sizes` of N and ``f``) by solvers/refine.resample, which
    keeps every part within Delta_max and V_max, gives every UE (and IRS) a share of each
    segment's time, and raises the times until each UE has ``Q_mbit`` [Mbit]."""
    s = sizes(N, f)
    edges = np.concatenate([n + np.arange(k) / k for n, k in enumerate(s)] + [[s.size]])
    return resample(sc, technique, p_c, N, Q_mbit, gains, edges=edges)
