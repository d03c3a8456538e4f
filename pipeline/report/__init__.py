"""Figures and tables, drawn from stored data only (docs/design.md section 1).

Modules here never import ``pipeline.solvers`` or cvxpy; each figure is one function:

* ``fig1.draw_fig1`` deployment map; ``fig2.draw_fig2`` rate check;
  ``trajectories.draw_fig3`` / ``draw_fig6`` trajectories; ``segments.draw_fig4`` speed and
  ``draw_fig5`` flight time per segment; ``energy.draw_fig7`` energy vs Q,
  ``energy.draw_convergence`` and the energy table; ``verification`` the verification archives
  of ``verify`` (P(Q met) tables, the robustness figures and statement);
* ``sources`` finds and reads the archives of a study; ``claims`` checks the paper's claims;
  ``markdown`` writes report.md; ``build`` ties them together.

This package __init__ stays import-free (its two entry points import lazily) so that
``import pipeline.report.fig2`` is cheap.
"""

from __future__ import annotations


def build_report(out, allow_missing: bool = False, studies_dir=None) -> int:
    """``python -m pipeline report``: see :func:`pipeline.report.build.build_report`."""
    from pipeline.report.build import build_report as _build

    return _build(out, allow_missing, studies_dir)


def draw_study(study_name: str, out, allow_missing: bool = True, studies_dir=None):
    """Draw the figure(s) of one study: see :func:`pipeline.report.build.draw_study`."""
    from pipeline.report.build import draw_study as _draw

    return _draw(study_name, out, allow_missing=allow_missing, studies_dir=studies_dir)
