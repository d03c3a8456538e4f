"""The figures: one registry of every figure the report draws, like the technique registry.

Each entry names the figure (the study key ``figure`` and the files
``<out>/figures/<name>.{png,pdf}``), the kind of study it draws, the studies whose archives it
reads (the first of them that has a study file), the function that draws it, its caption
(the paper's, Sec. V, or ours for the extras), a companion study whose cases it draws too,
and whether it is one of the paper's.  The study checks (a study's ``figure`` key), the
report's gathering and drawing, ``run``'s figures and report.md's captions all read it.

A leaf of the layers (stdlib only): the drawer is named as ``"module:function"`` and imported
by the report when it draws, so nothing here imports matplotlib.  Adding a figure is one entry
here plus its drawer, ``draw(data, out, name) -> [paths]``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Figure:
    name: str
    kind: str  # the kind of study it draws: "map", "rate" or "sca"
    sources: tuple[str, ...]  # studies it may read, in order; the first with a study file
    drawer: str  # "module:function", called (data, out, name=...) -> list of paths
    caption: str
    #: a second study whose cases of the same (technique, Q) it draws too, or ""
    companion: str = ""
    #: the companion is read only once it has been run into --out (else the figure is drawn
    #: without it, and its cases are not missing)
    companion_optional: bool = False
    paper: bool = False  # a figure of the paper (Sec. V)
    #: drawn by every ``report`` (its missing archives are an error): the paper's figures and
    #: the convergence figure; any other figure is drawn once its study has a folder under
    #: ``--out`` (it has been run)
    always: bool = False
    #: the kind of data it draws: "map" (a scenario), "rate" (Fig. 2's curve), "matching"
    #: (IRS matching's cases, else all), "cases" (every case of its studies)
    data: str = "cases"


_R = "pipeline.report."

#: every figure, in the report's order
REGISTRY: dict[str, Figure] = {
    f.name: f
    for f in (
        Figure(
            "fig1",
            "map",
            ("fig1",),
            _R + "fig1:draw_fig1",
            "Single UAV downlink system with K UEs and W IRSs (our deployment, README).",
            paper=True,
            always=True,
            data="map",
        ),
        Figure(
            "fig2",
            "rate",
            ("fig2",),
            _R + "fig2:draw",
            "Achievable rate: closed-form approximation vs simulation (SISU).",
            paper=True,
            always=True,
            data="rate",
        ),
        Figure(
            "fig3",
            "sca",
            ("fig3",),
            _R + "trajectories:draw_fig3",
            "UAV trajectories for the IRS matching case for different data constraints.",
            paper=True,
            always=True,
            data="matching",
        ),
        Figure(
            "fig4",
            "sca",
            ("fig4", "fig3"),
            _R + "segments:draw_fig4",
            "UAV flight speed with respect to the path segment n for the IRS matching case "
            "with different data constraints.",
            paper=True,
            always=True,
            data="matching",
        ),
        Figure(
            "fig5",
            "sca",
            ("fig5", "fig3"),
            _R + "segments:draw_fig5",
            "UAV flight time with respect to the path segment n for the IRS matching case "
            "with different data constraints.",
            paper=True,
            always=True,
            data="matching",
        ),
        Figure(
            "fig6",
            "sca",
            ("fig6", "fig7"),
            _R + "trajectories:draw_fig6",
            "UAV trajectories in extreme data constraints.",
            paper=True,
            always=True,
        ),
        Figure(
            "fig7",
            "sca",
            ("fig7",),
            _R + "energy:draw_fig7",
            "UAV energy consumption with respect to the data constraint.",
            paper=True,
            always=True,
        ),
        Figure(
            "convergence",
            "sca",
            ("fig7", "fig6"),
            _R + "energy:draw_convergence",
            "E_tot of each SCA iterate (iteration 0: hover and transmit at the UEs) per "
            "technique and data constraint (ours, not in the paper).",
            always=True,
        ),
        Figure(
            "discretization",
            "sca",
            ("discretization",),
            _R + "discretization:draw_discretization",
            "E_tot against the path budget N Delta_max under the paper's discretization at "
            "five N_headroom values, per data constraint; the star is the converged "
            "discretization's result (ours, not in the paper).",
            companion="fig7_converged",
        ),
        Figure(
            "fig7_converged",
            "sca",
            ("fig7_converged",),
            _R + "discretization:draw_fig7_converged",
            "Fig. 7 under the paper's discretization (dashed) and the converged one (solid) "
            "(ours, not in the paper).",
            companion="fig7",
        ),
        Figure(
            "fig7_plus",
            "sca",
            ("fig7_plus",),
            _R + "fig7_plus:draw_fig7_plus",
            "Fig. 7 with Algorithm 2's speed profile and transmit points optimised "
            "(low_complexity_speed), the paper's N; IRS matching under the converged N "
            "dotted (ours, not in the paper).",
            companion="fig7_converged",
            companion_optional=True,
        ),
    )
}

#: the paper's figures, in its order (``run paper`` draws these)
PAPER_FIGURES = tuple(f for f, fig in REGISTRY.items() if fig.paper)
#: our figures on the discretization N, each drawn from a study and its companion
DISCRETIZATION_FIGURES = ("discretization", "fig7_converged")
