"""Provenance of a run (docs/design.md section 3): versions, git commit, code fingerprint."""
from __future__ import annotations

import hashlib
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata as _md
from pathlib import Path


def _version(dist: str) -> str | None:
    try:
        return _md.version(dist)
    except _md.PackageNotFoundError:
        return None


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if out.returncode != 0:
            return None
        commit = out.stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return commit + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def package_version() -> str:
    """Version of this package (part of every case id)."""
    return _version("pipeline") or "0+unknown"


_GIT_CACHE: list = []

# The sources that determine a case's numbers: the model, the solvers, the configuration and
# the stage contract, and the Fig. 2 curve.  Their hash is the archive's code fingerprint.
_CODE_PATHS = ("model", "solvers", "config.py", "stage.py", "ratecurve.py")
#: the sources that determine a verification's numbers (pipeline/delivery.py and the model)
_VERIFIER_PATHS = ("model", "delivery.py")
_CODE_CACHE: list = []
_VERIFIER_CACHE: list = []


def _fingerprint(paths) -> str:
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in paths:
        p = root / name
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def verifier_fingerprint() -> str:
    """sha256 (16 hex) of the sources of a verification (``_VERIFIER_PATHS``), kept in a
    verification archive's provenance: ``verify`` recomputes one made by other code."""
    if not _VERIFIER_CACHE:
        _VERIFIER_CACHE.append(_fingerprint(_VERIFIER_PATHS))
    return _VERIFIER_CACHE[0]


def code_fingerprint() -> str:
    """sha256 (16 hex) of the sources that determine results (``_CODE_PATHS``).

    Kept in the provenance, not in the case id: ids stay stable across code versions so that
    ``diff`` can match the cases of an old and a new run, while the runner recomputes an
    archive whose fingerprint differs from the running code instead of serving it stale."""
    if not _CODE_CACHE:
        _CODE_CACHE.append(_fingerprint(_CODE_PATHS))
    return _CODE_CACHE[0]


def provenance(argv: list[str] | None = None, start: datetime | None = None) -> dict:
    """Provenance record of a run (docs/design.md section 3).  The git commit is looked up once per process."""
    if not _GIT_CACHE:
        _GIT_CACHE.append(_git_commit())
    return {
        "package": "pipeline",
        "package_version": package_version(),
        "git_commit": _GIT_CACHE[0],
        "code_fingerprint": code_fingerprint(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "cvxpy": _version("cvxpy"),
        "clarabel": _version("clarabel"),
        "rerun_sdk": _version("rerun-sdk"),
        "mcap": _version("mcap"),
        "platform": platform.platform(),
        "command_line": list(sys.argv if argv is None else argv),
        "utc_start": (start or datetime.now(timezone.utc)).isoformat(timespec="seconds"),
    }
