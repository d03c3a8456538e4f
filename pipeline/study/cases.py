"""Case identity: what determines a case's result, its id, and the id in an archive's name.

The case id is the first 12 hex digits of the sha256 of the canonical JSON (sorted keys,
shortest round-trip floats) of the case's identity: technique, resolved scenario, Q [Mbit] per
UE, solver options, and for a rate case its ``[rate]`` settings; not the package version, so
that a version bump keeps every id (the code fingerprint of an archive's provenance tells
code versions apart).  The same inputs give the same id in every study, on every machine.

An archive proves what it is (:func:`pipeline.store.archive.read_archive` calls
:func:`identity_problem`): the id in its file name (``<technique>_Q<Q>_<id>.mcap``), the id
stored in its ``case`` metadata, and the id recomputed here from its own ``case``,
``scenario`` and ``provenance`` metadata must all be equal.  A copied or renamed file, or one
whose metadata was edited, is therefore never served as another case.

It also holds what a study expands into: :class:`Case` (one technique at one data
constraint, with its id and archive file name) and :func:`expand_study`.  It sits above the
study schema (it imports ``schema``, ``deployments`` and ``jsonvalues``) so that the archive
reader, the runner, the sweep and the report share one definition.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.model.rate import PAIRED
from pipeline.study.jsonvalues import dumps, plain
from pipeline.study.schema import REFINEMENT_KEYS, Scenario, SolverOptions, Study

#: the SCA accelerations and their defaults, left out of case ids at those defaults
#: (:func:`determining_solver`)
DEFAULT_ACCELERATIONS = {
    "acceleration": SolverOptions().acceleration,
    "coarse_to_fine": SolverOptions().coarse_to_fine,
}

#: ``<anything>_<12 hex digits>.mcap``: the case id carried by an archive's file name
_NAME_ID = re.compile(r"_([0-9a-f]{12})\.mcap$")


def identity_from_dicts(
    technique: str,
    scenario: dict,
    Q_mbit,
    solver: dict,
    rate: dict | None = None,
    legacy_version: str | None = None,
    start: str | None = None,
) -> dict:
    """Everything that determines a case's result (hashed into its id), from the plain dicts
    an archive records (:func:`case_identity` takes the typed objects).

    ``scenario`` and ``solver`` are the plain dicts of :class:`pipeline.study.schema.Scenario` and
    :class:`pipeline.study.schema.SolverOptions` (``to_dict()``), ``Q_mbit`` the per-UE data
    constraints [Mbit] (empty for a rate case), ``rate`` the ``[rate]`` settings of a rate
    case (Fig. 2).  The package version is not part of it: a version bump keeps every id,
    so that ``diff`` compares two versions case by case (the code fingerprint of the
    provenance tells the code apart).  ``legacy_version``: the identity of an archive
    written before that, whose id included its package version.  ``start``: the id of the
    case whose plan starts this one's SCA (a step of a reliability search,
    pipeline/study/reliability.py), None for the start ``solver.initial`` names."""
    solver = determining_solver(solver)
    if technique == "low_complexity_speed":  # only these keys reach its stage
        solver = {k: v for k, v in solver.items() if k in LOW_COMPLEXITY_SPEED_KEYS}
    elif technique in PAIRED:  # Algorithm 2 and its variant run no SCA: the SCA's accelerations
        for key in DEFAULT_ACCELERATIONS:  # do not determine its result
            solver.pop(key, None)
    d = {
        "technique": str(technique),
        "scenario": scenario,
        "Q_mbit": [float(q) for q in np.atleast_1d(np.asarray(Q_mbit, dtype=float))],
        "solver": solver,
    }
    if legacy_version is not None:
        d["package_version"] = str(legacy_version)
    if rate is not None:
        d["rate"] = rate
    if start is not None:
        d["start"] = str(start)
    return d


#: the solver keys that determine a ``low_complexity_speed`` result (its case id): the
#: margin, Algorithm 2's g rule and the TSP (the SCA's keys never reach its stage;
#: solver.no_fly is refused with it)
LOW_COMPLEXITY_SPEED_KEYS = ("chi_mbit", "g_rule", "tsp_heuristic_above")


def determining_solver(solver: dict) -> dict:
    """The solver options that determine a result (``solver`` as stored: ``to_dict()``); an
    archive written before a key existed and one with that key at its default agree, so
    that a case keeps its id across code versions (``diff`` compares them case by case):
    with the paper's discretization, :data:`pipeline.study.schema.REFINEMENT_KEYS` are left out,
    and ``acceleration`` and ``coarse_to_fine`` are left out at their defaults
    (:data:`DEFAULT_ACCELERATIONS`; an archive from before them, made by plain Algorithm 1,
    has the same id: the code fingerprint of its provenance, not the id, tells the two code
    versions apart)."""
    out = dict(solver)
    if out.get("discretization", "paper") == "paper":
        out = {k: v for k, v in out.items() if k not in REFINEMENT_KEYS}
    for key, default in DEFAULT_ACCELERATIONS.items():
        if key in out and out[key] == default:
            del out[key]
    return out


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
    return _ids_from_metadata(case, scenario, provenance)[0]


def _ids_from_metadata(case: dict, scenario: dict, provenance: dict) -> tuple[str, str]:
    """(the case id by today's identity, by the identity of archives written before the
    package version left it)."""
    kind = case.get("kind", "sca")
    Q = case["Q_mbit"] if kind in ("sca", "verify") else []
    rate = case["rate"] if kind == "rate" else None

    def one(legacy):
        cid = case_id(
            identity_from_dicts(
                case["technique"],
                scenario,
                Q,
                case["solver"],
                rate=rate,
                legacy_version=legacy,
                start=case.get("start_case_id"),
            )
        )
        if kind == "verify":  # the id of the verification of case cid with these settings
            cid = case_id(verification_identity(cid, case["settings"]))
        return cid

    current, version = one(None), provenance.get("package_version")
    return current, (one(version) if version is not None else current)


def identity_problem(path: Path, case: dict, scenario: dict, provenance: dict) -> str | None:
    """Why the archive at ``path`` is not the case it claims to be, or None if it is: the id in
    its file name, the stored id and the id recomputed from its metadata must be equal."""
    stored = case.get("case_id")
    named = id_from_filename(path)
    if named is None:
        return (
            f"the file name carries no case id (expected '<technique>_Q<Q>_<12 hex>.mcap'); "
            f"stored id {stored}"
        )
    if stored != named:
        return f"case id mismatch: the file name says {named}, the archive holds case {stored}"
    try:
        recomputed, legacy = _ids_from_metadata(case, scenario, provenance)
    except (KeyError, TypeError, ValueError) as e:
        return f"cannot recompute its case id from its metadata ({type(e).__name__}: {e})"
    if stored not in (recomputed, legacy):  # legacy: written when ids held the version
        return (
            f"case id mismatch: the archive says {stored}, but its own case, scenario and "
            f"solver metadata give {recomputed} (edited metadata)"
        )
    return None


def verification_identity(source_case_id: str, settings: dict) -> dict:
    """What determines a verification (``python -m pipeline verify``): the verified case's id
    and the settings of :meth:`pipeline.study.schema.VerifySettings.settings` (hashed into its
    id)."""
    return {"verifies": str(source_case_id), "settings": dict(settings)}


#: the folder of a study's verification archives, ``<out>/<study>/verify/``
VERIFY_DIR = "verify"


def verification_filename(technique: str, Q_mbit: float, settings: dict, vid: str) -> str:
    """``<technique>_Q<Q>_<los>-<blockage>[<cell>m]_<id>.mcap``: the file of one
    verification (its id last, as for every archive)."""
    tag = f"{settings['los']}-{settings['blockage']}"
    if settings.get("blockage_cell_m") is not None:
        tag += f"{settings['blockage_cell_m']:g}m"
    return f"{technique}_Q{q_tag(float(Q_mbit))}_{tag}_{vid}.mcap"


def verification_path(case: "Case", settings: dict, out: Path) -> Path:
    """Where the verification of ``case`` with ``settings`` lives under ``out``:
    ``<out>/<study>/verify/<technique>_Q<Q>_<los>-<blockage>[<cell>m]_<id>.mcap``."""
    vid = case_id(verification_identity(case.case_id, settings))
    return (
        Path(out)
        / case.study
        / VERIFY_DIR
        / verification_filename(case.technique, case.Q_mbit, settings, vid)
    )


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
    #: the rate study itself (its [rate] curve settings), for a kind = "rate" case only
    rate_study: Study | None = field(default=None, compare=False, repr=False)
    #: the point of the study's ``[sweep]`` axes other than Q_mbit: ``(("solver.N_headroom",
    #: 0.5), ...)``; empty for a study without axes
    axes: tuple = ()
    deployment: int | None = None  # its deployment in a kind = "deployments" study
    #: its step of a reliability search (pipeline/study/reliability.py; a label only), None
    #: for a case of the study itself
    step: int | None = None
    #: the id of the case whose plan starts its SCA (in its id), None: ``solver.initial``
    start_id: str | None = None
    #: that plan, (q [m], T [s], tau [s], eta [s] or None), carried to the worker that
    #: computes the case (workers need no shared file system)
    start_plan: tuple | None = field(default=None, compare=False, repr=False)

    def label(self) -> str:
        """``matching Q=300``, with the case's deployment and its point of the other sweep
        axes if any (``d3 matching Q=300``, ``matching Q=300 solver.N_headroom = 1``): how
        progress lines, run and verify name a case."""
        if self.kind != "sca":
            return self.technique
        where = f"d{self.deployment} " if self.deployment is not None else ""
        step = f"step {self.step}" if self.step is not None else ""
        return " ".join(
            filter(
                None,
                (f"{where}{self.technique} Q={q_tag(self.Q_mbit)}", self.axes_label(), step),
            )
        )

    def axes_label(self) -> str:
        """The swept keys and values of this case, e.g. ``solver.N_headroom = 0.5``."""
        return axes_label(self.axes)

    @property
    def Q_vector(self) -> np.ndarray:
        """[K] data constraint per UE [Mbit]."""
        return np.full(len(self.scenario.q_U), float(self.Q_mbit))

    def meta(self) -> dict:
        """The ``case`` metadata record of the archive."""
        rate = {}
        if self.kind == "rate":
            assert self.rate_study is not None  # every rate case carries its study (_rate_cases)
            rate = {"rate": self.rate_study.rate.to_dict()}
        return {
            "study": self.study,
            "case_id": self.case_id,
            "technique": self.technique,
            "Q_mbit": self.Q_vector.tolist() if self.kind == "sca" else None,
            "solver": self.solver.to_dict(),
            **rate,
            **({"deployment": self.deployment} if self.deployment is not None else {}),
            **({"reliability_step": self.step} if self.step is not None else {}),
            **({"start_case_id": self.start_id} if self.start_id is not None else {}),
        }

    def path(self, out: Path) -> Path:
        return Path(out) / self.study / self.filename


def case_identity(
    technique: str,
    scenario: Scenario,
    Q_mbit,
    solver: SolverOptions,
    rate: dict | None = None,
    start: str | None = None,
) -> dict:
    """Everything that determines a case's result (hashed into its id), from the typed
    Scenario and SolverOptions (:func:`identity_from_dicts` of their ``to_dict()``)."""
    return identity_from_dicts(
        technique, scenario.to_dict(), Q_mbit, solver.to_dict(), rate=rate, start=start
    )


def q_tag(q: float) -> str:
    """Q [Mbit] as it appears in archive names and progress lines: ``10``, ``2.5``."""
    return f"{q:g}"


def axes_label(axes) -> str:
    """``key = value, ...`` of a point of a sweep (``((key, value), ...)``); "" for none."""
    return ", ".join(f"{k} = {axes_value_text(v)}" for k, v in axes)


def axes_value_text(v) -> str:
    """A swept value as text: ``0.5``, ``paper``, ``[[10, 70], [70, 10]]``."""
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(axes_value_text(x) for x in v) + "]"
    return str(v)


def sca_case(
    study_name: str,
    technique: str,
    Q_mbit: float,
    scenario: Scenario,
    solver: SolverOptions,
    axes: tuple = (),
    deployment: int | None = None,
    step: int | None = None,
    start: str | None = None,
    start_plan: tuple | None = None,
) -> Case:
    """The SCA case of ``technique`` at per-UE data constraint ``Q_mbit`` [Mbit] on
    ``scenario`` with ``solver``, its id and archive file name; ``axes``: its point of the
    study's sweep (a label only: the id depends on the values, not on which were swept).
    ``step``, ``start``, ``start_plan``: a step of a reliability search, the id of the case
    whose plan ``start_plan`` starts its SCA (in its id)."""
    K = len(scenario.q_U)
    q = float(Q_mbit)
    cid = case_id(case_identity(technique, scenario, np.full(K, q), solver, start=start))
    return Case(
        study_name,
        technique,
        q,
        scenario,
        solver,
        cid,
        f"{technique}_Q{q_tag(q)}_{cid}.mcap",
        axes=tuple(axes),
        deployment=deployment,
        step=step,
        start_id=start,
        start_plan=start_plan,
    )


def _rate_cases(study: Study) -> list[Case]:
    ident = case_identity("rate_curve", study.scenario, [], study.solver, rate=study.rate.to_dict())
    cid = case_id(ident)
    return [
        Case(
            study.name,
            "rate_curve",
            0.0,
            study.scenario,
            study.solver,
            cid,
            f"rate_curve_{cid}.mcap",
            kind="rate",
            rate_study=study,
        )
    ]


def _sca_cases(study: Study) -> list[Case]:
    """techniques x the sweep's axes (``Study.grid``) x Q_mbit."""
    return [
        sca_case(study.name, t, q, sc, opt, axes)
        for t in study.techniques
        for axes, sc, opt in study.grid()
        for q in study.Q_mbit
    ]


def _deployment_cases(study: Study) -> list[Case]:
    """Deployment-major, then techniques x Q_mbit on each drawn layout
    (pipeline/study/deployments.py: deployment i from default_rng([seed, i])); the layout is in
    the case's scenario, so in its id, and its index is a label only."""
    from pipeline.study.deployments import scenarios

    return [
        sca_case(study.name, t, q, sc, study.solver, deployment=i)
        for i, sc in enumerate(scenarios(study))
        for t in study.techniques
        for q in study.Q_mbit
    ]


#: how each kind of study expands into cases (docs/design.md section 7: a new kind adds its
#: expansion here); a map study (Fig. 1) has none
_EXPANSIONS = {
    "map": lambda study: [],
    "rate": _rate_cases,
    "sca": _sca_cases,
    "deployments": _deployment_cases,
}


def expand_study(study: Study) -> list[Case]:
    """The cases of a study, in run order: for an SCA study technique-major, then the
    points of its ``[sweep]`` axes (the last axis fastest), then Q as given."""
    return _EXPANSIONS[study.kind](study)
