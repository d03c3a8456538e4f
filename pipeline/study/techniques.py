"""The techniques: one registry of every technique the pipeline solves a case with.

Each entry names the technique, its label in the paper's figures, the module of its stage
(a generator of :class:`pipeline.study.stage.Iterate` records, then one Result; the module defines
``stage(technique, scenario, Q_mbit, options)``), its plotting style, and the weight of its
run-time estimate.  Config validation, the solver dispatch (:func:`pipeline.solvers.stage`),
the sweep's scheduling and the report's styles all read it.

It is a leaf of the layers (stdlib only, no solver imported): the report reads labels and
styles here without importing a solver.  Adding a technique is one entry here plus its stage
module (docs/design.md section 7).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Technique:
    """One technique of the registry.

    Parameters
    ----------
    name : str
        The key in study files (``techniques = [...]``) and archive names.
    label : str
        The paper's name for it, the legend label of every figure.
    stage_module : str
        The module whose ``stage(technique, scenario, Q_mbit [Mbit], options)`` computes a
        case (:func:`pipeline.solvers.stage` imports it by name).
    color, linestyle, marker : str
        Its matplotlib style in every figure.
    cost_weight : float
        The scheduling estimate of a case's wall time, ``cost_weight * (10 + Q [Mbit])`` [s].
    """

    name: str
    label: str  # the paper's name for it, the legend label of every figure
    stage_module: str  # the module whose ``stage(technique, sc, Q_mbit, options)`` runs it
    color: str  # matplotlib colour
    linestyle: str  # matplotlib line style
    marker: str  # matplotlib marker
    #: scheduling estimate of a case's wall time, w (10 + Q [Mbit]) [s], measured on the
    #: default scenario (N = 328): matching 30 s at Q = 100 and 50 s at 200, no IRS 11 s at
    #: 100, general 3 s at 100.  Only the order matters: the longest cases start first.
    cost_weight: float


#: every technique, in the order of the figures' legends
REGISTRY: dict[str, Technique] = {
    t.name: t
    for t in (
        Technique("general", "General IRS usage", "pipeline.solvers.sca", "C0", "-", "o", 0.03),
        Technique("matching", "IRS matching", "pipeline.solvers.sca", "C1", "--", "s", 0.27),
        Technique(
            "low_complexity",
            "Low complexity",
            "pipeline.solvers.lowcomplexity",
            "C2",
            "-.",
            "^",
            0.005,
        ),
        Technique(
            "low_complexity_speed",
            "Low complexity, optimised speed and g",
            "pipeline.solvers.lowcomplexity_speed",
            "C4",
            "-",
            "D",
            0.01,
        ),
        Technique("no_irs", "No IRS", "pipeline.solvers.sca", "C3", ":", "v", 0.1),
    )
}

#: the technique names, in legend order
NAMES = tuple(REGISTRY)
