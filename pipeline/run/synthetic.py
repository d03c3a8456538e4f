"""A synthetic stage for tests and benchmarks of the observers (archive, live view, runner).

It follows the stage contract of :mod:`pipeline.study.stage` with plausible shapes and values but
solves nothing; its statuses are the real ones (``initial``, then Clarabel's ``Solved``) and
its Result converges and is feasible.  Behaviour is controlled by arguments or, for subprocess
tests, by the
environment: ``PIPELINE_FAKE_SLEEP_S`` (seconds per iteration), ``PIPELINE_FAKE_FAIL_Q``
(raise at this Q [Mbit]), ``PIPELINE_FAKE_KILL_Q`` (the process computing this Q [Mbit] kills
itself with SIGKILL at iteration 2, as an out-of-memory kill would), ``PIPELINE_FAKE_ITERATIONS``.
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np

from pipeline.study.outcomes import INITIAL
from pipeline.study.stage import Iterate, Record, Result


def fake_stage(
    technique: str,
    sc,
    Q_mbit,
    options,
    start=None,
    *,
    iterations: int | None = None,
    N: int = 40,
    sleep_s: float | None = None,
    fail_q: float | None = None,
) -> Iterator[Record]:
    """Same signature as :func:`pipeline.solvers.stage`.  Deterministic in its inputs."""
    import time

    iterations = int(os.environ.get("PIPELINE_FAKE_ITERATIONS", iterations or 6))
    sleep_s = float(os.environ.get("PIPELINE_FAKE_SLEEP_S", sleep_s or 0.0))
    env_fail = os.environ.get("PIPELINE_FAKE_FAIL_Q")
    fail_q = float(env_fail) if env_fail else fail_q
    env_kill = os.environ.get("PIPELINE_FAKE_KILL_Q")
    kill_q = float(env_kill) if env_kill else None
    Q = np.asarray(Q_mbit, dtype=float)
    K, W = len(sc.q_U), len(sc.q_I)
    q0, qF = np.asarray(sc.q_0, float), np.asarray(sc.q_F, float)
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    base = q0 + s * (qF - q0)
    ue = np.asarray(sc.q_U, float)
    seed = int(1000 * Q[0]) + len(technique)
    rng = np.random.default_rng(seed)
    wiggle = rng.normal(size=(N + 1, 2))
    wiggle[0] = wiggle[-1] = 0.0
    q = base
    energy = np.nan
    for i in range(iterations + 1):
        pull = (1.0 - 0.5**i) * 0.3 * min(float(Q[0]) / 10.0, 1.0)
        near = ue[np.argmin(((base[:, None, :] - ue[None]) ** 2).sum(-1), axis=1)]
        q = base + pull * (near - base) + 0.1 * wiggle / (i + 1)
        q[0], q[-1] = q0, qF
        seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
        T = seg / 18.3 + 0.01 * (i + 1) * float(Q[0])
        sched = np.argmin(((q[:-1, None, :] - ue[None]) ** 2).sum(-1), axis=1)
        tau = np.zeros((N, K))
        tau[np.arange(N), sched] = T
        eta = (np.repeat(tau[:, None, :], W, axis=1) / W) if technique == "matching" else None
        A = np.sqrt(tau + 1.0)
        energy = float(np.sum(T) * 150.0 - 1e-3 * i)
        if fail_q is not None and abs(float(Q[0]) - fail_q) < 1e-12 and i == 2:
            raise FloatingPointError(f"synthetic numerical failure at Q = {fail_q} Mbit")
        if kill_q is not None and abs(float(Q[0]) - kill_q) < 1e-12 and i == 2:
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        yield Iterate(
            iteration=i,
            q_m=q,
            T_s=T,
            tau_s=tau,
            eta_s=eta,
            A=A,
            objective_j=np.nan if i == 0 else energy - 1.0,
            energy_j=energy,
            solver_status=INITIAL if i == 0 else "Solved",
            solve_time_s=0.001 * i,
            build_time_s=0.002,
        )
        if sleep_s:
            time.sleep(sleep_s)
    yield Result(
        technique=technique,
        Q_mbit=Q,
        energy_j=energy,
        q_m=q,
        T_s=T,
        tau_s=tau,
        eta_s=eta,
        data_mbit=Q * 1.0001,
        feasible=True,
        converged=True,
        iterations=iterations,
        status="Solved",
        wall_time_s=0.01,
        residuals={"data_mbit": -1e-6, "V_max_m": -0.5},
    )


def demo_study(techniques=("matching", "general"), Q=(1.0, 2.5), name: str = "demo"):
    """A small validated SCA study (default scenario) for tests."""
    from pipeline.study.assemble import study_from_dict

    return study_from_dict(
        {"techniques": list(techniques), "sweep": {"Q_mbit": list(Q)}}, name, f"{name}.toml"
    )


def install_fake_stage(stage=None) -> None:
    """Route every technique of the runner to ``stage`` (default :func:`fake_stage`).
    Process-global: for subprocess drivers; tests use the ``fake_solver`` fixture instead."""
    from pipeline import solvers

    solvers.stage = stage or fake_stage
