"""Provenance of a run (docs/design.md section 3): versions, git commit, code fingerprint."""
from __future__ import annotations

import ast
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
    """Version of this package (in the provenance record; not part of the case id)."""
    return _version("pipeline") or "0+unknown"


_GIT_CACHE: list = []

# What determines a case's numbers: the model, the solvers, the stage contract, the Fig. 2
# curve, and of pipeline/config.py the scenario and solver schema (not its checks and
# messages).  (path under pipeline/, the names of its top-level definitions that count, or
# None for all of them.)  Their fingerprint is the archive's code fingerprint.
_CODE_SOURCES = (("model", None), ("solvers", None), ("stage.py", None),
                 ("ratecurve.py", None),
                 ("config.py", ("Scenario", "SolverOptions", "RateCurve",
                                "no_fly_safe_radius")))
#: what determines a verification's numbers (pipeline/delivery.py and the model)
_VERIFIER_SOURCES = (("model", None), ("delivery.py", None))
_CODE_CACHE: list = []
_VERIFIER_CACHE: list = []


class _Normalised(ast.NodeTransformer):
    """A definition's code without what cannot change a number: docstrings (and comments
    and layout, which ast drops), and where an import comes from (``from ..model.rate import
    f`` and ``from .rate import f`` are one import of ``f``), so that moving a module keeps
    the fingerprint."""

    def _body(self, node):
        body = node.body
        if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
        self.generic_visit(node)
        return node

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _body

    def visit_ImportFrom(self, node):
        return ast.ImportFrom(module=None, names=node.names, level=0)


def definition_digests(source: str, names=None) -> list[str]:
    """sha256 of each top-level definition (function, class, assignment, ...) of the Python
    ``source`` (of those named ``names`` if given), normalised (:class:`_Normalised`); module
    imports and the module docstring are left out.  Where a definition lives, and in what
    order, does not matter: the fingerprints sort these digests."""
    tree = ast.parse(source)
    out = []
    for i, node in enumerate(tree.body):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if (i == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            continue
        if names is not None and getattr(node, "name", None) not in names:
            continue
        node = _Normalised().visit(node)
        out.append(hashlib.sha256(ast.dump(node).encode()).hexdigest())
    return out


def _fingerprint(sources, root: Path | None = None) -> str:
    """sha256 (16 hex) of the sorted :func:`definition_digests` of ``sources`` ((path under
    ``root``, names or None), ``root`` defaulting to this package's folder): by content, so a
    moved module, a reworded docstring or an edited message of config's checks keep it."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent
    digests = []
    for name, names in sources:
        p = root / name
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            digests += definition_digests(f.read_text(encoding="utf-8"), names)
    return hashlib.sha256("\n".join(sorted(digests)).encode()).hexdigest()[:16]


def verifier_fingerprint() -> str:
    """sha256 (16 hex) of the sources of a verification (``_VERIFIER_SOURCES``), kept in a
    verification archive's provenance: ``verify`` recomputes one made by other code."""
    if not _VERIFIER_CACHE:
        _VERIFIER_CACHE.append(_fingerprint(_VERIFIER_SOURCES))
    return _VERIFIER_CACHE[0]


def code_fingerprint() -> str:
    """sha256 (16 hex) of the sources that determine results (``_CODE_SOURCES``).

    Kept in the provenance, not in the case id: ids stay stable across code versions so that
    ``diff`` can match the cases of an old and a new run, while the runner recomputes an
    archive whose fingerprint differs from the running code instead of serving it stale."""
    if not _CODE_CACHE:
        _CODE_CACHE.append(_fingerprint(_CODE_SOURCES))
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
