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

It also holds what a study expands into: :class:`Case` (one technique at one data
constraint, with its id and archive file name) and :func:`expand_study`.  This module sits just
above ``config`` (it imports config, ``messages`` and ``provenance``) so that the archive
reader, the runner, the sweep and the report share one definition.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Scenario, SolverOptions, Study
from .messages import plain, dumps
from .provenance import package_version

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
    return hashlib.sha256(dumps(plain(identity_)).encode()).hexdigest()[:12]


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


@dataclass(frozen=True)
class Case:
    """One technique at one data constraint.  ``Q_mbit`` is per UE [Mbit], the same for all K."""

    study: str
    technique: str
    Q_mbit: float
    scenario: Scenario
    solver: SolverOptions
    case_id: str
    filename: str
    kind: str = "sca"
    study_obj: Study | None = field(default=None, compare=False, repr=False)  # rate cases only
    deployment: int | None = None  # its deployment in a kind = "deployments" study

    @property
    def Q_vector(self) -> np.ndarray:
        """[K] data constraint per UE [Mbit]."""
        return np.full(len(self.scenario.q_U), float(self.Q_mbit))

    def meta(self) -> dict:
        """The ``case`` metadata record of the archive."""
        return {"study": self.study, "case_id": self.case_id, "technique": self.technique,
                "Q_mbit": self.Q_vector.tolist() if self.kind == "sca" else None,
                "solver": self.solver.to_dict(),
                **({"rate": self.study_obj.rate.to_dict()} if self.kind == "rate" else {}),
                **({"deployment": self.deployment} if self.deployment is not None else {})}

    def path(self, out: Path) -> Path:
        return Path(out) / self.study / self.filename


def case_identity(technique: str, scenario: Scenario, Q_mbit, solver: SolverOptions,
                  rate: dict | None = None) -> dict:
    """Everything that determines a case's result (hashed into its id; :mod:`pipeline.cases`)."""
    return identity(technique, scenario.to_dict(), Q_mbit, solver.to_dict(),
                    package_version(), rate=rate)


def _qtag(q: float) -> str:
    return f"{q:g}"


def expand_study(study: Study) -> list[Case]:
    """The cases of a study, in run order (technique-major, then Q as given).  A map study
    (Fig. 1) has none."""
    if study.kind == "map":
        return []
    if study.kind == "rate":
        ident = case_identity("rate_curve", study.scenario, [], study.solver,
                              rate=study.rate.to_dict())
        cid = case_id(ident)
        return [Case(study.name, "rate_curve", 0.0, study.scenario, study.solver, cid,
                     f"rate_curve_{cid}.mcap", kind="rate", study_obj=study)]
    if study.kind == "deployments":  # deployment-major, then as below (pipeline/deployments.py)
        from .deployments import scenarios

        return [c for i, sc in enumerate(scenarios(study))
                for c in _sca_cases(study, sc, deployment=i)]
    return _sca_cases(study, study.scenario)


def _sca_cases(study: Study, scenario: Scenario, deployment: int | None = None) -> list[Case]:
    """The techniques x Q cases of ``study`` on ``scenario``."""
    K = len(scenario.q_U)
    cases = []
    for t in study.techniques:
        for q in study.Q_mbit:
            cid = case_id(case_identity(t, scenario, np.full(K, float(q)), study.solver))
            cases.append(Case(study.name, t, float(q), scenario, study.solver, cid,
                              f"{t}_Q{_qtag(float(q))}_{cid}.mcap", deployment=deployment))
    return cases
