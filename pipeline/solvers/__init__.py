"""Solver stages: generators that yield Iterates and then one Result (pipeline.study.stage).

They know nothing of files, MCAP or Rerun; observers are attached by the runner.
"""

from __future__ import annotations

from typing import Iterator

from pipeline.study.stage import Record


def stage(technique: str, sc, Q_mbit, options, start=None) -> Iterator[Record]:
    """The stage of one case, from the module the technique registry names.

    Parameters
    ----------
    technique : str
        A key of :data:`pipeline.study.techniques.REGISTRY` (``general``, ``matching``,
        ``low_complexity``, ``no_irs``).
    sc : pipeline.study.schema.Scenario
        The scenario (positions [m], powers [W], bandwidth [Hz], ...; paper Sec. V).
    Q_mbit : array of float, shape (K,)
        The per-UE data constraints [Mbit].
    options : pipeline.study.schema.SolverOptions
        The solver settings (epsilon, backend, discretization, ...).
    start : tuple or None
        A plan (q [m], T [s], tau [s], eta [s] or None) that the SCA starts from instead of
        ``options.initial`` (a step of a reliability search); only the SCA techniques'
        stages take it.

    Returns
    -------
    iterator of pipeline.study.stage.Record
        The stage's generator: an Iterate per SCA iteration (iteration 0: the start), then
        one Result (q [m], T [s], tau [s], eta [s], E_tot [J], residuals against the
        original problem (P1)).

    Raises
    ------
    ValueError
        ``technique`` is not in the registry.
    """
    import importlib

    from pipeline.study.techniques import REGISTRY

    if technique not in REGISTRY:
        raise ValueError(f"unknown technique {technique!r}")
    module = importlib.import_module(REGISTRY[technique].stage_module)
    if start is not None:
        return module.stage(technique, sc, Q_mbit, options, start=start)
    return module.stage(technique, sc, Q_mbit, options)


#: the registry's dispatch itself, :func:`stage` as defined here (a test may put another
#: function at ``pipeline.solvers.stage``; a run tells them apart by this object)
DISPATCH = stage
