"""Solver stages: generators that yield Iterates and then one Result (pipeline.study.stage).

They know nothing of files, MCAP or Rerun; observers are attached by the runner.
"""

from __future__ import annotations

from typing import Iterator

from pipeline.study.stage import Record


def stage(technique: str, sc, Q_mbit, options) -> Iterator[Record]:
    """The stage of one case: ``technique`` at per-UE data constraints ``Q_mbit`` [Mbit] [K],
    from the module the registry names (:mod:`pipeline.study.techniques`)."""
    import importlib

    from pipeline.study.techniques import REGISTRY

    if technique not in REGISTRY:
        raise ValueError(f"unknown technique {technique!r}")
    module = importlib.import_module(REGISTRY[technique].stage_module)
    return module.stage(technique, sc, Q_mbit, options)
