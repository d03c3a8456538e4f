"""Reproducible study pipeline for Cho & Choi, "IRS-Aided Energy Efficient UAV Communication".

Kept import-free (beyond the stdlib) so that ``python -m pipeline --help`` is fast:
:func:`open_study` (the notebook API, :mod:`pipeline.api`) is imported on first use.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pipeline")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["open_study", "__version__"]


def __getattr__(name):
    if name == "open_study":
        from pipeline.api import open_study

        return open_study
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
