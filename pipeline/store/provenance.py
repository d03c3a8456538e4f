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
    root = Path(__file__).resolve().parent.parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if out.returncode != 0:
            return None
        commit = out.stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
        return commit + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def package_version() -> str:
    """Version of this package (in the provenance record; not part of the case id)."""
    return _version("pipeline") or "0+unknown"


_GIT_CACHE: list = []

# What determines a case's numbers: the model, the solvers (with the stage contract and the
# Fig. 2 curve); of the study schema the scenario and solver dataclasses (not the checks and
# messages of study/); which solver statuses count as solved; which stage module computes each
# technique.  Each entry: a path under pipeline/ (a file, or a folder's *.py), the names of its
# top-level definitions that count (None: all; a listed name must be defined there exactly
# once), the files of a folder left out.  Paths only say where to read: the digests are of
# content, so a moved definition or module keeps the fingerprint.
_CODE_SOURCES = (
    ("model", None, ("delivery.py",)),  # delivery.py is the verifier's
    ("solvers", None, ()),
    ("study/stage.py", None, ()),
    ("study/schema.py", ("Scenario", "SolverOptions", "RateCurve"), ()),
    ("study/outcomes.py", ("SOLVED_STATUSES",), ()),
)


def _stage_modules() -> list[str]:
    """Which stage module computes each technique (the technique registry, as it is at run
    time): part of the code fingerprint; a technique's label, colour or cost estimate is not."""
    from pipeline.study.techniques import REGISTRY

    return sorted(f"technique {t.name} -> {t.stage_module}" for t in REGISTRY.values())


#: what determines a verification's numbers: the model and its delivery verifier
_VERIFIER_SOURCES = (("model", None, ("nofly.py",)),)
#: the libraries whose versions change numbers: part of both fingerprints
_LIBRARIES = ("numpy", "scipy", "cvxpy", "clarabel")
_CODE_CACHE: list = []
_VERIFIER_CACHE: list = []


def _is_docstring(node) -> bool:
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    )


class _Normalised(ast.NodeTransformer):
    """A definition's code without what cannot change a number: docstrings (comments and
    layout ast drops), type annotations, the order of consecutive imports
    (:func:`_imports_in_order`), and the module path of an import from inside this package (``from
    ..model.rate import f`` and ``from .rate import f`` are one import of ``f``), so that
    moving a module keeps the fingerprint.  An import from outside keeps its module
    (``from math import isclose`` is not ``from numpy import isclose``), and every import
    keeps the names it binds (``import a as b``)."""

    def _body(self, node):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            node.returns = None  # a type annotation computes nothing
        if node.body and _is_docstring(node.body[0]):
            node.body = node.body[1:] or [ast.Pass()]
        node.body = _imports_in_order(node.body) or [ast.Pass()]
        self.generic_visit(node)
        return node

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _body

    def visit_arg(self, node):
        node.annotation = None
        return node

    def visit_AnnAssign(self, node):
        # the type is left out, the statement kept (in a dataclass it makes a field)
        node.annotation = ast.Constant("annotation")
        self.generic_visit(node)
        return node

    def visit_ImportFrom(self, node):
        inside = _is_inside(node)
        return ast.ImportFrom(module=None if inside else node.module, names=node.names, level=0)


def _is_inside(node) -> bool:
    """Whether ``node`` is a ``from`` import of this package (relative, or ``pipeline...``)."""
    return isinstance(node, ast.ImportFrom) and (
        node.level > 0 or (node.module or "").split(".")[0] == "pipeline"
    )


def _imports_in_order(body: list) -> list:
    """``body`` with each run of consecutive imports in one canonical order, and without the
    plain imports of package definitions (``from ..model.rate import f``: ``f`` itself is
    hashed, as at the top level): the order of imports that bind distinct names cannot
    change a number, and an import sorter reorders them.  A run in which two imports bind
    one name is kept whole and in order (the later binding wins).  Left as a limit: an
    import with side effects at import time would commute all the same."""
    out: list[ast.stmt] = []
    run: list[ast.Import | ast.ImportFrom] = []

    def flush():
        # two imports of one name: the run keeps its order and every import (the later
        # binding wins, also over a package definition of that name)
        bound = [a.asname or a.name.split(".")[0] for n in run for a in n.names]
        if len(set(bound)) != len(bound):
            for n in run:  # in order, each with its module (normalising drops a package's)
                where = "." * getattr(n, "level", 0) + (getattr(n, "module", None) or "")
                out.extend([ast.Expr(ast.Constant(f"import from {where}")), n])
            run.clear()
            return
        kept = [
            n
            for n in run
            if not (_is_inside(n) and all(a.asname in (None, a.name) for a in n.names))
        ]
        # by the text an import has once normalised: where a package module lives does not
        # decide the order
        kept.sort(
            key=lambda n: (
                _text(ast.ImportFrom(module=None, names=n.names, level=0))
                if _is_inside(n)
                else _text(n)
            )
        )
        out.extend(kept)
        run.clear()

    for n in body:
        if isinstance(n, (ast.Import, ast.ImportFrom)):
            run.append(n)
            continue
        flush()
        out.append(n)
    flush()
    return out


def _text(node) -> str:
    """``node`` as text that is the same on every Python version from 3.11 (ast.dump is not:
    3.12 adds ``type_params``, 3.13 leaves out empty fields): fields in their order, empty,
    None and ``type_params`` fields and the expression context left out."""
    if isinstance(node, ast.AST):
        parts = []
        for name in node._fields:
            if name in ("type_params", "ctx", "type_comment", "kind"):
                continue
            value = getattr(node, name, None)
            if value is None or value == []:
                continue
            parts.append(f"{name}={_text(value)}")
        return f"{type(node).__name__}({', '.join(parts)})"
    if isinstance(node, list):
        return "[" + ", ".join(_text(v) for v in node) + "]"
    return repr(node)


def _bound(node) -> list[str]:
    """The names a top-level statement binds (a def, a class, assignment targets)."""
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return [node.name]
    targets = (
        node.targets
        if isinstance(node, ast.Assign)
        else [node.target]
        if isinstance(node, (ast.AnnAssign, ast.AugAssign))
        else []
    )
    return [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]


def _import_bindings(node) -> list[str]:
    """What a top-level import binds, as text: ``name <- module.attr`` for an import from
    outside the package; from inside only an alias (``g <- f``): a plain import of a package
    definition adds nothing (the definition itself is hashed), so moving code between
    modules, which adds and removes such imports, keeps the fingerprint."""
    inside = _is_inside(node)
    out = []
    for a in node.names:
        bound = a.asname or a.name.split(".")[0]
        if isinstance(node, ast.Import):
            out.append(f"import {bound} <- {a.asname and a.name or a.name.split('.')[0]}")
        elif inside:
            if a.asname and a.asname != a.name:
                out.append(f"import {a.asname} <- (package).{a.name}")
        else:
            out.append(f"import {bound} <- {node.module}.{a.name}")
    return out


def definition_digests(source: str, names=None, where: str = "source") -> list[str]:
    """sha256 of each top-level statement of the Python ``source`` (of those that bind one of
    ``names`` if given: each must be bound exactly once, else ValueError naming ``where``),
    normalised (:class:`_Normalised`, :func:`_text`), and the names its imports bind
    (:func:`_import_bindings`); the module docstring is left out.  Where a statement lives
    does not matter (the fingerprints sort these digests), so moving code
    between modules keeps them."""
    tree = ast.parse(source)
    out, found = [], []
    imported: dict[str, list[str]] = {}  # name -> where each top-level import takes it from
    for i, node in enumerate(tree.body):
        if i == 0 and _is_docstring(node):
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            if names is None:
                out += _import_bindings(node)
                inside = _is_inside(node)
                for a in node.names:
                    origin = getattr(node, "module", None) or ""
                    if inside:  # where it comes from, for a name that two imports bind
                        origin = "." * getattr(node, "level", 0) + origin
                    imported.setdefault(a.asname or a.name.split(".")[0], []).append(
                        f"{origin}.{a.name}"
                    )
            continue
        if names is not None:
            hit = [n for n in _bound(node) if n in names]
            if not hit:
                continue
            found += hit
        node = _Normalised().visit(node)
        out.append(hashlib.sha256(_text(node).encode()).hexdigest())
    # a name that two top-level imports bind: the later wins, so their order counts
    out += [f"shadowed {n} <- {' then '.join(w)}" for n, w in imported.items() if len(w) > 1]
    if names is not None and sorted(found) != sorted(names):
        raise ValueError(
            f"{where}: the code fingerprint needs {', '.join(sorted(names))} "
            f"each defined once at top level, found {', '.join(sorted(found))}; "
            f"update provenance._CODE_SOURCES where they moved"
        )
    return out


def _fingerprint(sources, root: Path | None = None, extra=()) -> str:
    """sha256 (16 hex) of the sorted :func:`definition_digests` of ``sources`` ((path under
    ``root``, names or None, file names left out), ``root`` defaulting to ``pipeline/``), of
    the versions of :data:`_LIBRARIES` and of the lines ``extra``: by content, so a moved
    module, a reworded docstring or an edited message of the study checks keep it; another
    numpy or Clarabel changes it."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent.parent
    digests = [f"{lib}=={_version(lib)}" for lib in _LIBRARIES] + list(extra)
    for name, names, left_out in sources:
        p = root / name
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            if f.name in left_out:
                continue
            digests += definition_digests(f.read_text(encoding="utf-8"), names, str(f))
    # a set: an import that several modules make (numpy as np) counts once
    return hashlib.sha256("\n".join(sorted(set(digests))).encode()).hexdigest()[:16]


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
        _CODE_CACHE.append(_fingerprint(_CODE_SOURCES, extra=_stage_modules()))
    return _CODE_CACHE[0]


def stage_fingerprint(stage, registry: bool) -> str:
    """The code fingerprint of the archives that ``stage`` computes: :func:`code_fingerprint`
    for the technique registry's dispatch (``registry``: ``stage`` is
    ``pipeline.solvers.DISPATCH``); for any other stage function (``run_study(...,
    stage=...)``) that and :func:`_callable_digest` of the function hashed together, so that
    its archives are never served to a run of the registry's stages, nor the other way
    round, nor to another function, and are served to the next run of the same function
    (a killed run resumes).  Computed by the client and handed to the workers."""
    if registry:
        return code_fingerprint()
    mark = f"{code_fingerprint()} stage {_callable_digest(stage)}"
    return hashlib.sha256(mark.encode()).hexdigest()[:16]


def _callable_digest(f) -> str:
    """sha256 of what a stage function is, not of the state it holds (a closure's list of
    calls grows between runs): for a function its ``module:qualname``, its code (bytecode,
    constants, names; nested code too), its source and the whole source file it is defined
    in (the helpers and constants beside it); for a ``functools.partial`` that of its
    function and its arguments; for a callable object that of its class; then what
    ``functools.wraps`` wrapped.  Code in other modules that the function calls is not seen:
    after changing it, run with ``--force`` (``force=True``)."""
    import functools
    import inspect

    parts: list[str] = []
    seen: set[int] = set()

    def code_text(code) -> str:
        consts = [code_text(c) if hasattr(c, "co_code") else repr(c) for c in code.co_consts]
        return f"{code.co_code.hex()} {consts} {code.co_names}"

    def add(g, depth: int = 0) -> None:
        if g is None or id(g) in seen or depth > 8:
            return
        seen.add(id(g))
        if isinstance(g, functools.partial):
            import cloudpickle

            parts.append(
                "partial "
                + hashlib.sha256(
                    cloudpickle.dumps((g.args, sorted(g.keywords.items())), protocol=5)
                ).hexdigest()
            )
            add(g.func, depth + 1)
            return
        parts.append(f"{getattr(g, '__module__', None)}:{getattr(g, '__qualname__', None)}")
        code = getattr(g, "__code__", None)
        if code is None and not isinstance(g, type):  # a callable object: its class's code
            call = next(
                (vars(k)["__call__"] for k in type(g).__mro__ if "__call__" in vars(k)), None
            )
            parts.append(f"{type(g).__module__}:{type(g).__qualname__}")
            code = getattr(call, "__code__", None)
        if code is not None:
            parts.append(code_text(code))
        owner = g if code is getattr(g, "__code__", None) else type(g)
        try:
            parts.append(inspect.getsource(owner))
        except (OSError, TypeError):
            pass
        try:  # the whole module it is defined in: the helpers and constants beside it
            parts.append(Path(inspect.getsourcefile(owner) or "").read_text(encoding="utf-8"))
        except (OSError, TypeError):
            pass
        add(getattr(g, "__wrapped__", None), depth + 1)

    add(f)
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def provenance(argv: list[str] | None = None, start: datetime | None = None) -> dict:
    """Provenance record of a run (docs/design.md section 3).  The git commit is looked up
    once per process."""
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
