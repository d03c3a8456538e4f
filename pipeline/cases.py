"""Case identity: what determines a case's result, its id, and the id in an archive's name.

The case id is the first 12 hex digits of the sha256 of the canonical JSON (sorted keys,
shortest round-trip floats) of the case's identity: technique, resolved scenario, Q [Mbit] per
UE, solver options, package version, and for a rate case its ``[rate]`` settings.  The same
inputs give the same id in every study, on every machine.

An archive proves what it is (:func:`pipeline.archive.read_archive` calls
:func:`identity_problem`): the id in its file name (``<technique>_Q<Q>_<id>.mcap``), the id
stored in its ``case`` metadata, and the id recomputed here from its own ``case``,
``scenario`` and ``provenance`` metadata must all be equal.  A copied or renamed file, or one
whose metadata was edited, is therefore never served as another case.

This module sits just above ``config`` (it imports only ``messages`` and numpy) so that the
archive reader, the runner and the report share one definition.
"""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np

from .messages import _plain, dumps

#: ``<anything>_<12 hex digits>.mcap``: the case id carried by an archive's file name
_NAME_ID = re.compile(r"_([0-9a-f]{12})\.mcap$")


def identity(technique: str, scenario: dict, Q_mbit, solver: dict, package_version: str,
             rate: dict | None = None) -> dict:
    """Everything that determines a case's result (hashed into its id).

    ``scenario`` and ``solver`` are the plain dicts of :class:`pipeline.config.Scenario` and
    :class:`pipeline.config.SolverOptions` (``to_dict()``), ``Q_mbit`` the per-UE data
    constraints [Mbit] (empty for a rate case), ``rate`` the ``[rate]`` settings of a rate
    case (Fig. 2)."""
    d = {"technique": str(technique), "scenario": scenario,
         "Q_mbit": [float(q) for q in np.atleast_1d(np.asarray(Q_mbit, dtype=float))],
         "solver": solver, "package_version": str(package_version)}
    if rate is not None:
        d["rate"] = rate
    return d


def case_id(identity_: dict) -> str:
    """12 hex digits of sha256 over the canonical JSON of ``identity_``."""
    return hashlib.sha256(dumps(_plain(identity_)).encode()).hexdigest()[:12]


def id_from_filename(path: Path) -> str | None:
    """The case id an archive's file name carries (``..._<id>.mcap``), or None."""
    m = _NAME_ID.search(Path(path).name)
    return m.group(1) if m else None


def id_from_metadata(case: dict, scenario: dict, provenance: dict) -> str:
    """The case id recomputed from an archive's own ``case``, ``scenario`` and ``provenance``
    metadata records (raises KeyError/TypeError/ValueError if a needed field is missing or
    malformed)."""
    kind = case.get("kind", "sca")
    Q = case["Q_mbit"] if kind == "sca" else []
    return case_id(identity(case["technique"], scenario, Q, case["solver"],
                            provenance["package_version"],
                            rate=case["rate"] if kind == "rate" else None))


def identity_problem(path: Path, case: dict, scenario: dict, provenance: dict) -> str | None:
    """Why the archive at ``path`` is not the case it claims to be, or None if it is: the id in
    its file name, the stored id and the id recomputed from its metadata must be equal."""
    stored = case.get("case_id")
    named = id_from_filename(path)
    if named is None:
        return (f"the file name carries no case id (expected '<technique>_Q<Q>_<12 hex>.mcap'); "
                f"stored id {stored}")
    if stored != named:
        return f"case id mismatch: the file name says {named}, the archive holds case {stored}"
    try:
        recomputed = id_from_metadata(case, scenario, provenance)
    except (KeyError, TypeError, ValueError) as e:
        return f"cannot recompute its case id from its metadata ({type(e).__name__}: {e})"
    if recomputed != stored:
        return (f"case id mismatch: the archive says {stored}, but its own case, scenario and "
                f"solver metadata give {recomputed} (edited metadata)")
    return None
