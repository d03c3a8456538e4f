"""Where each figure's data come from: studies -> cases -> archives, each read once.

A study's cases are found the way the runner names them: ``cases.expand_study`` gives the
cases, and the case store (:meth:`pipeline.store.casestore.CaseStore.archived`) the archive of
each: ``<out>/<study>/<technique>_Q<Q>_<id>.mcap``, else the same case id archived under
another study's folder (after ``run fig7``, Figs. 3-6 read fig7's cases).  Nothing here
computes a result: a case without a complete archive is a :class:`Missing` record naming the
study and the case.  :class:`ArchiveStore` caches every archive it has read by file identity
(device, inode), so figures that share cases (Figs. 3-5, Fig. 7) read each file once, also
when the runner hard-links a shared case into several study folders.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.store.archive import (
    PARTIAL_SUFFIX,
    Archive,
    ArchiveError,
    ArchiveMismatch,
    partial_path,
    read_archive,
)
from pipeline.store.casestore import CaseStore
from pipeline.study.cases import axes_label, identity_problem
from pipeline.study.figures import REGISTRY as FIGURES
from pipeline.study.load import STUDIES_DIR, load_study
from pipeline.study.outcomes import Verdict, judge_result
from pipeline.study.schema import Study


def source_study(figure: str, studies_dir: Path | None = None) -> str:
    """Name of the study that ``figure`` draws: the first of its registered sources
    (:data:`pipeline.study.figures.REGISTRY`) with a study file in ``studies_dir`` (default:
    the bundled ``pipeline/studies/``).  Figs. 4-5 use their own study file if there is one,
    else the Fig. 3 cases (the paper: "the scenario equivalent to Fig. 3")."""
    names = FIGURES[figure].sources
    for n in names:
        if (Path(studies_dir or STUDIES_DIR) / f"{n}.toml").is_file():
            return n
    return names[0]


@dataclass(frozen=True)
class Missing:
    """Something a figure needs that is not there: a study file or a case's archive."""

    study: str
    reason: str
    technique: str | None = None
    Q_mbit: float | None = None
    case_id: str | None = None
    path: Path | None = None
    rejected: bool = False  # the file exists but fails verification: corrupt or another case

    def line(self) -> str:
        """One line naming the study and the case, e.g. for stderr and report.md."""
        if self.case_id is None:
            return f"study {self.study}: {self.reason}"
        q = "" if self.Q_mbit is None else f" Q={self.Q_mbit:g} Mbit"
        return f"study {self.study}: case {self.technique}{q} (id {self.case_id}): {self.reason}"


@dataclass
class CaseData:
    """One case of a study with its archive read back."""

    study: str
    technique: str
    Q_mbit: float  # per-UE data constraint [Mbit]
    case_id: str
    path: Path
    archive: Archive
    #: the case's point of its study's ``[sweep]`` axes other than Q (``cases.Case.axes``)
    axes: tuple = ()
    #: its deployment in a kind = "deployments" study (``cases.Case.deployment``: this
    #: study's, whichever study's folder its archive was read from)
    deployment: int | None = None

    def value(self, key: str):
        """The archived value of a study key ``scenario.X`` or ``solver.X`` of this case (a
        solver key absent from an older archive has its default)."""
        section, name = key.split(".", 1)
        if section == "scenario":
            return self.archive.scenario[name]
        from pipeline.study.schema import SolverOptions

        return (self.archive.case.get("solver") or {}).get(name, getattr(SolverOptions(), name))

    def _model_value(self, key: str) -> float:
        """A value of the model that computed this case (``V_e_mps``, ``V_me_mps``,
        ``P_hover_w``: :func:`pipeline.model.power.reference_values`) as its archive recorded
        it, so an old archive reports its own; computed from its archived scenario only where
        the archive predates that record."""
        model = self.archive.provenance.get("model") or {}
        if key in model:
            return float(model[key])
        from types import SimpleNamespace

        from pipeline.model.power import reference_values

        return float(reference_values(SimpleNamespace(**self.archive.scenario))[key])

    @property
    def V_e(self) -> float:
        """The maximum-range speed V_e = argmin P(V)/V [m/s] of this case's model."""
        return self._model_value("V_e_mps")

    @property
    def V_me(self) -> float:
        """The maximum-endurance speed V_me = argmin P(V) [m/s] of this case's model."""
        return self._model_value("V_me_mps")

    @property
    def result(self):
        return self.archive.result

    @property
    def verdict(self) -> Verdict:
        """The outcome of the archived result (:mod:`pipeline.study.outcomes`)."""
        return judge_result(self.archive.result)

    @property
    def ok(self) -> bool:
        """Converged and feasible: drawn with filled markers; any other case is hollow and
        listed under its figure."""
        return self.verdict.ok

    def label(self) -> str:
        """``matching Q = 40 Mbit (id d2b6d60384b5)``, with the sweep point of a study with
        axes: ``matching Q = 40 Mbit, solver.N_headroom = 1 (id ...)``."""
        axes = f", {axes_label(self.axes)}" if self.axes else ""
        return f"{self.technique} Q = {self.Q_mbit:g} Mbit{axes} (id {self.case_id})"

    @property
    def scenario(self) -> dict:
        return self.archive.scenario


@dataclass
class StudyData:
    """The archived cases of one study (``cases``) and what is missing (``missing``)."""

    name: str
    study: Study | None
    cases: list[CaseData] = field(default_factory=list)
    missing: list[Missing] = field(default_factory=list)

    def technique(self, t: str) -> list[CaseData]:
        """Cases of technique ``t``, by ascending Q."""
        return sorted((c for c in self.cases if c.technique == t), key=lambda c: c.Q_mbit)

    @property
    def techniques(self) -> list[str]:
        seen = []
        for c in self.cases:
            if c.technique not in seen:
                seen.append(c.technique)
        return seen

    @property
    def Q_values(self) -> list[float]:
        return sorted({c.Q_mbit for c in self.cases})

    def at(self, technique: str, Q: float) -> CaseData | None:
        for c in self.cases:
            if c.technique == technique and c.Q_mbit == Q:
                return c
        return None


@dataclass
class RateCurveData:
    """Fig. 2 data: the ``/rate/curve`` fields, the scenario, and where they came from."""

    curve: dict
    scenario: dict
    path: Path
    provenance: dict


def missing_reason(path: Path, err: ArchiveError | None) -> str:
    if partial_path(path).is_file() or str(path).endswith(PARTIAL_SUFFIX):
        return f"incomplete archive {partial_path(path)} (interrupted or failed run)"
    if err is not None and os.path.lexists(path):
        msg = str(err)
        return msg if msg.startswith(str(path)) else f"{path}: {msg}"  # names the file
    return f"no archive {path}"


def is_rejected(path: Path) -> bool:
    """Whether the archive at ``path`` exists (a file, or anything that is not absent) but
    could not be verified: never drawn, and an error even with ``--allow-missing``."""
    return os.path.lexists(path) and not str(path).endswith(PARTIAL_SUFFIX)


class ArchiveStore:
    """Reads the archives of studies under ``out``; every file is read at most once.
    Study files are looked up in ``studies_dir`` (default: the bundled ``pipeline/studies/``)."""

    def __init__(self, out: Path, studies_dir: Path | None = None):
        self.out = Path(out)
        #: finds a case's archive in its own study folder, else under another study's
        self.cases = CaseStore(self.out)
        self.studies_dir = Path(studies_dir or STUDIES_DIR)
        #: by file identity (device, inode), or by absolute path where the file is absent
        self._archives: dict[tuple[int, int] | str, Archive | ArchiveError] = {}
        self._studies: dict[str, StudyData] = {}
        #: files read elsewhere for the report (verification archives and their sources,
        #: pipeline/report/verification.py), by file identity
        self._also_read: set[tuple] = set()

    def read(self, path: Path) -> Archive:
        """The archive at ``path`` (cached by file identity, so hard links of one archive are
        read once); raises :class:`ArchiveError` like read_archive."""
        key: tuple[int, int] | str
        try:
            st = os.stat(path)
            key = (st.st_dev, st.st_ino)
        except FileNotFoundError:
            key = os.path.abspath(path)
        except OSError as e:  # a symlink loop, a folder that is a file: unreadable, not absent
            raise ArchiveError(f"{path}: cannot read ({e.strerror})") from None
        if key not in self._archives:
            try:
                self._archives[key] = read_archive(path)
            except ArchiveError as e:
                self._archives[key] = e
        got = self._archives[key]
        if isinstance(got, ArchiveError):
            raise got
        # the file was verified once, under its first name; every other name of it (a hard
        # link) must carry the same case id, else it is another case's archive
        why = identity_problem(Path(path), got.case, got.scenario, got.provenance)
        if why is not None:
            raise ArchiveMismatch(f"{path}: {why}")
        return got

    def note_read(self, path: Path) -> None:
        """Count ``path`` as read for the report (read by other code; a missing file is not
        counted), once per file (hard links are one file)."""
        try:
            st = os.stat(path)
        except OSError:
            return
        self._also_read.add((st.st_dev, st.st_ino))

    @property
    def n_read(self) -> int:
        """Number of distinct archive files read so far, verification archives included (a
        rejected file was read; a missing one, cached under its path, was not)."""
        return len({key for key in self._archives if isinstance(key, tuple)} | self._also_read)

    def load(self, name: str) -> Study | None:
        """The study ``name`` (``<studies_dir>/NAME.toml``), or None if there is no such file.
        An invalid study file raises :class:`ConfigError` (bad input, exit 2)."""
        path = self.studies_dir / f"{name}.toml"
        if not path.is_file():
            return None
        return load_study(str(path))

    def study(self, name: str, study: Study | None = None) -> StudyData:
        """Every case of SCA study ``name`` with its archive, plus what is missing.  ``study``:
        use this Study (e.g. one changed by ``--set``) instead of the study file."""
        if name in self._studies and study is None:
            return self._studies[name]
        from pipeline.study.cases import expand_study

        study = study if study is not None else self.load(name)
        data = StudyData(name, study)
        if study is None:
            data.missing.append(
                Missing(name, f"no study file {self.studies_dir / (name + '.toml')}")
            )
        else:
            for case in expand_study(study):
                path = self.cases.archived(case)
                try:
                    arch = self.read(path)
                except ArchiveError as e:
                    data.missing.append(
                        Missing(
                            name,
                            missing_reason(path, e),
                            case.technique,
                            case.Q_mbit,
                            case.case_id,
                            path,
                            rejected=is_rejected(path),
                        )
                    )
                    continue
                data.cases.append(
                    CaseData(
                        name,
                        case.technique,
                        case.Q_mbit,
                        case.case_id,
                        path,
                        arch,
                        case.axes,
                        case.deployment,
                    )
                )
        self._studies[name] = data
        return data

    def rate_curve(self, name: str = "fig2") -> tuple[RateCurveData | None, list[Missing]]:
        """Fig. 2 data: the verified MCAP archive of the rate case (``/rate/curve``).  The
        unverifiable ``rate_curve.json`` of early versions is not read."""
        from pipeline.study.cases import expand_study

        study = self.load(name)
        if study is None:
            return None, [Missing(name, f"no study file {self.studies_dir / (name + '.toml')}")]
        case = expand_study(study)[0]
        path = self.cases.archived(case)
        err = None
        if os.path.lexists(path):
            try:
                arch = self.read(path)
            except ArchiveError as e:
                err = e
            else:
                curve = {c: arch.rate_curve[c].to_numpy() for c in arch.rate_curve.columns}
                curve.update(arch.rate_info)
                return RateCurveData(curve, arch.scenario, path, arch.provenance), []
        return None, [
            Missing(
                name,
                missing_reason(path, err),
                case.technique,
                None,
                case.case_id,
                path,
                rejected=is_rejected(path),
            )
        ]

    def all_archives(self) -> list[tuple[str, Path, Archive]]:
        """(study, path, archive) of every case read so far, in study order."""
        rows = []
        for name, data in self._studies.items():
            rows += [(name, c.path, c.archive) for c in data.cases]
        return rows


def map_scenario(store: ArchiveStore, name: str = "fig1") -> dict:
    """Scenario of the deployment map: study ``name`` if its file exists, else the defaults."""
    from pipeline.study.schema import Scenario

    study = store.load(name)  # an invalid study file raises ConfigError
    return (study.scenario if study is not None else Scenario()).to_dict()
