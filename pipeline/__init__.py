"""Reproducible study pipeline for Cho & Choi, "IRS-Aided Energy Efficient UAV Communication".

Kept import-free (beyond the stdlib) so that ``python -m pipeline --help`` is fast.
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pipeline")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
