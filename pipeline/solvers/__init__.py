"""Solver stages: generators that yield Iterates and then one Result (pipeline.stage).

They know nothing of files, MCAP or Rerun; observers are attached by the runner.
"""
from __future__ import annotations

from typing import Iterator

from ..stage import Record


def stage(technique: str, sc, Q_mbit, options) -> Iterator[Record]:
    """The stage of one case: ``technique`` at per-UE data constraints ``Q_mbit`` [Mbit] [K]."""
    if technique == "low_complexity":
        from .lowcomplexity import solve as solve_lc

        return solve_lc(sc, Q_mbit, options)
    if technique in ("general", "matching", "no_irs"):
        from .sca import solve

        return solve(sc, technique, Q_mbit, options)
    raise ValueError(f"unknown technique {technique!r}")
