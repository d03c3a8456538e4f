"""Figures and tables, drawn from stored data only (DESIGN.md section 4).

Modules here never import ``pipeline.solvers`` or cvxpy; each figure is one function.
This package __init__ stays import-free so that ``import pipeline.report.fig2`` is cheap.
"""
