"""The archives of a study as pandas tables, for notebooks: :func:`open_study`. ::

    import pipeline
    s = pipeline.open_study("fig7")                  # reads artifacts/fig7/*.mcap
    s.results                                        # one row per case
    s.iterates.query("technique == 'matching'")      # one row per case and SCA iteration
    s.trajectory(("matching", 300))                  # one row per path segment

Everything comes from the archives of a finished run (``python -m pipeline run STUDY``),
read through the same verified path as ``report`` (:class:`pipeline.report.sources.ArchiveStore`
and :func:`pipeline.store.archive.read_archive`): an archive that fails verification (corrupt,
truncated, another case's file) raises :class:`pipeline.store.archive.ArchiveError` naming the file
and is never served.  A case without a complete archive (never run, or interrupted: only a
``.partial``) is left out of every table and listed in :attr:`StudyTables.missing`.

This module is the top reader layer, above the report: it reads archives and study files and
never imports a solver, cvxpy or clarabel, so opening a study is quick and needs no solver
installed.

Tables (units in the column names: ``_j`` [J], ``_mbit`` [Mbit], ``_s`` [s], ``_m`` [m]; UEs
numbered k = 1..K as in the paper):

``results``, one row per archived case, in the study's run order (technique-major, then Q as
the study gives it):

===================  ================================================================
``study``            study name
``case_id``          12 hex digits (the archive's case id)
``technique``        ``general``, ``matching``, ``no_irs`` or ``low_complexity``
``Q_mbit``           per-UE data constraint Q [Mbit] (the same for every UE)
``deployment``       a ``kind = "deployments"`` study only: the deployment's number i (its
                     layout is drawn from ``[deployments] seed`` and i)
``<section>.<key>``  one column per other ``[sweep]`` axis of the study, e.g.
                     ``solver.N_headroom``: the case's value of that key
``energy_j``         E_tot of the result [J]
``outcome``          :mod:`pipeline.study.outcomes`: ``converged``, ``not_converged``,
                     ``solver_stopped`` or ``infeasible``
``outcome_detail``   the outcome in words, e.g. ``converged at iteration 5``
``iterations``       SCA iterations of the result (0: closed form, Algorithm 2)
``feasible``         the result meets every constraint of the original problem
``converged``        the stage's own convergence flag
``solver_status``    Clarabel's status of the last subproblem, or ``closed_form``
``data_ue<k>_mbit``  data delivered to UE k [Mbit], one column per UE
``N``                path segments [-]
``refinements``      path refinements of ``solver.discretization = "converged"`` [-]
``flight_time_s``    mission time sum_n T_n [s]
``path_length_m``    path length sum_n Delta_n [m]
``wall_time_s``      wall time of the stage [s]
``archive``          path of the archive (str)
===================  ================================================================

``iterates``, one row per case and iteration (iteration 0 is the initial point; a closed form
has only iteration 0; ``sum(results.iterations + 1)`` rows): ``study``, ``case_id``,
``technique``, ``Q_mbit``, ``iteration``, ``energy_j`` (E_tot recomputed with P(V) [J]),
``objective_j`` (value of the convex subproblem [J]; NaN at iteration 0 and for
``refined``, ``resampled`` and ``extrapolated`` iterates),
``solver_status`` (``refined``: the start of a refinement; ``resampled``: the end of the
coarse phase, solvers/coarse.py; ``extrapolated``: a point beyond the last two SCA iterates,
solvers/extrapolate.py), ``N``, ``refinement`` (how many refinements came before it),
``coarsening`` (segments of the problem's N merged into one: > 1 in the coarse phase of
``solver.coarse_to_fine``), ``flight_time_s`` (sum_n T_n [s]), ``tau_total_s`` (sum of tau
over segments and UEs [s]), ``path_length_m`` [m], ``solve_time_s``, ``build_time_s`` [s],
``ipm_iterations`` (interior-point iterations of the subproblem solve [-]), ``recovery``
(how a subproblem the solver did not solve at once was recovered; "" for none), ``g``
(``low_complexity_speed``: the iterate's transmit-point weights g_k of eq. (76) [-],
comma-separated; "" for every other technique; its ``objective_j`` is the dual bound of
its fixed-path problem [J]).

:meth:`StudyTables.trajectory`, one row per path segment: see its docstring.

``layouts``, one row per UE and IRS of each layout the archived cases were solved on (the
positions that the deployment statistics need): ``study``, ``deployment`` (a ``kind =
"deployments"`` study: the deployment's number i, one layout each; else ``layout``, 0, 1,
... in the order the cases first use them, one per distinct (q_U, q_I, H_U, H_I) of the
archived cases), ``node`` (``UE`` or ``IRS``), ``k`` (its number, 1..K or 1..W), ``x_m``,
``y_m``, ``height_m`` (H_U or H_I) [m], and ``cases`` (how many archived cases were solved
on it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from pipeline.model.power import segment_lengths, speeds
from pipeline.report.sources import ArchiveStore, CaseData, Missing
from pipeline.store.archive import ArchiveError
from pipeline.study.load import STUDIES_DIR, load_study
from pipeline.study.schema import ConfigError, Study


def _case_K(c: CaseData, default: int) -> int:
    """The UEs of the case's own archived scenario (``default`` if it names none) [-]."""
    q_U = (c.archive.scenario or {}).get("q_U")
    return len(q_U) if q_U is not None else default


#: columns of :attr:`StudyTables.iterates`
ITERATE_COLUMNS = (
    "study",
    "case_id",
    "technique",
    "Q_mbit",
    "iteration",
    "energy_j",
    "objective_j",
    "solver_status",
    "N",
    "refinement",
    "coarsening",
    "flight_time_s",
    "tau_total_s",
    "path_length_m",
    "solve_time_s",
    "build_time_s",
    "ipm_iterations",
    "recovery",
    "g",
)

#: formats of :meth:`StudyTables.export` (``python -m pipeline export --format``)
EXPORT_FORMATS = ("csv", "parquet")
#: folder of the exported tables under ``<out>/<study>/``
EXPORT_DIR = "export"

#: units of the columns of :meth:`StudyTables.trajectory` (also in each frame's ``attrs``)
TRAJECTORY_UNITS = {
    "n": "-",
    "x": "m",
    "y": "m",
    "x_end": "m",
    "y_end": "m",
    "T": "s",
    "V": "m/s",
    "tau_ue<k>": "s",
    "eta_ue<k>": "s",
}


@dataclass
class StudyTables:
    """The archived cases of one SCA study, as pandas tables (see the module docstring).

    Parameters
    ----------
    name : str
        The study's name (its file name without ``.toml``).
    study : pipeline.study.schema.Study
        The validated study file.
    out : pathlib.Path
        The artifact root (``--out``).
    cases : list of pipeline.report.sources.CaseData
        The archives read (verified), one per case.
    missing : list of pipeline.report.sources.Missing
        The cases without a complete archive; each ``line()`` names the study, the case and
        the file.

    Attributes
    ----------
    results : pandas.DataFrame
        One row per archived case: technique, Q_mbit [Mbit], the sweep axes, E_tot [J],
        flight time [s], iterations, outcome (columns in the module docstring).
    layouts : pandas.DataFrame
        One row per UE and IRS of each layout the cases were solved on: positions and
        heights [m], per deployment in a deployments study (module docstring).
    K : int
        The most UEs of any archived case [-].
    """

    name: str
    study: Study
    out: Path
    cases: list[CaseData] = field(default_factory=list)
    missing: list[Missing] = field(default_factory=list)

    @cached_property
    def K(self) -> int:
        """The most UEs of any archived case (the study's scenario's when none is) [-]: the
        per-UE columns are ``..._ue1`` to ``..._ue<K>``, NaN beyond a case's own K (a
        ``scenario.q_U`` axis gives cases of different K)."""
        K = len(self.study.scenario.q_U)
        return max((_case_K(c, K) for c in self.cases), default=K)

    @property
    def axes(self) -> list[str]:
        """The study's ``[sweep]`` keys other than Q_mbit (``solver.N_headroom``, ...): one
        column each in :attr:`results`, after ``Q_mbit`` (and after ``deployment``, the
        deployment's number, in a ``kind = "deployments"`` study)."""
        return [k for k, _ in self.study.axes]

    @property
    def _deployments(self) -> list[str]:
        return ["deployment"] if self.study.kind == "deployments" else []

    # ------------------------------------------------------------------ layouts

    @cached_property
    def layouts(self):
        """One row per UE and IRS of each layout (pandas DataFrame; module docstring)."""
        import pandas as pd

        key = "deployment" if self.study.kind == "deployments" else "layout"
        found: dict = {}  # (q_U, q_I, heights) -> [its label, its cases]
        for c in self.cases:
            sc = c.archive.scenario  # every archive records its whole scenario
            nodes = (
                tuple(map(tuple, sc["q_U"])),
                tuple(map(tuple, sc["q_I"])),
                float(sc["H_U"]),
                float(sc["H_I"]),
            )
            if key == "deployment":
                label = c.deployment
                nodes = (label, *nodes)
            else:
                label = found[nodes][0] if nodes in found else len(found)
            found.setdefault(nodes, [label, 0])[1] += 1
        rows = []
        for nodes, (label, n) in found.items():
            q_U, q_I, H_U, H_I = nodes[-4:]
            for name, pts, h in (("UE", q_U, H_U), ("IRS", q_I, H_I)):
                for k, (x, y) in enumerate(pts):
                    rows.append(
                        {
                            "study": self.name,
                            key: label,
                            "node": name,
                            "k": k + 1,
                            "x_m": float(x),
                            "y_m": float(y),
                            "height_m": h,
                            "cases": n,
                        }
                    )
        cols = ["study", key, "node", "k", "x_m", "y_m", "height_m", "cases"]
        return pd.DataFrame(rows, columns=cols).astype(
            {
                "k": "int64",
                "x_m": "float64",
                "y_m": "float64",
                "height_m": "float64",
                "cases": "int64",
            }
        )

    # ------------------------------------------------------------------ results, iterates

    @cached_property
    def results(self):
        """One row per archived case (pandas DataFrame; columns in the module docstring)."""
        import pandas as pd

        rows = [self._result_row(c) for c in self.cases]
        cols = [
            "study",
            "case_id",
            "technique",
            "Q_mbit",
            *self._deployments,
            *self.axes,
            "energy_j",
            "outcome",
            "outcome_detail",
            "iterations",
            "feasible",
            "converged",
            "solver_status",
            *[f"data_ue{k + 1}_mbit" for k in range(self.K)],
            "N",
            "refinements",
            "flight_time_s",
            "path_length_m",
            "wall_time_s",
            "archive",
        ]
        df = pd.DataFrame(rows, columns=cols)
        return df.astype(
            {
                "Q_mbit": "float64",
                "energy_j": "float64",
                "iterations": "int64",
                "feasible": "bool",
                "converged": "bool",
                "N": "int64",
            }
        )

    def _result_row(self, c: CaseData) -> dict:
        r = c.result
        v = c.verdict
        T = np.asarray(r.T_s, float)
        row = {
            "study": self.name,
            "case_id": c.case_id,
            "technique": c.technique,
            "Q_mbit": float(c.Q_mbit),
            **{k: c.value(k) for k in self.axes},
            **{k: c.deployment for k in self._deployments},
            "energy_j": float(r.energy_j),
            "outcome": v.outcome,
            "outcome_detail": v.detail(),
            "iterations": int(r.iterations),
            "feasible": bool(r.feasible),
            "converged": bool(r.converged),
            "solver_status": str(r.status),
            "N": int(T.size),
            "refinements": int(r.refinements),
            "flight_time_s": float(T.sum()),
            "path_length_m": float(segment_lengths(r.q_m).sum()),
            "wall_time_s": float(r.wall_time_s),
            "archive": str(c.path),
        }
        data = np.asarray(r.data_mbit, float).ravel()
        for k in range(self.K):
            row[f"data_ue{k + 1}_mbit"] = float(data[k]) if k < data.size else float("nan")
        return row

    @cached_property
    def iterates(self):
        """One row per archived case and SCA iteration (pandas DataFrame, long form; columns
        in the module docstring)."""
        import pandas as pd

        rows = []
        for c in self.cases:
            for it in c.archive.records:
                T = np.asarray(it.T_s, float)
                rows.append(
                    {
                        "study": self.name,
                        "case_id": c.case_id,
                        "technique": c.technique,
                        "Q_mbit": float(c.Q_mbit),
                        "iteration": int(it.iteration),
                        "energy_j": float(it.energy_j),
                        "objective_j": float(it.objective_j),
                        "solver_status": str(it.solver_status),
                        "N": int(T.size),
                        "refinement": int(it.refinement),
                        "coarsening": int(it.coarsening),
                        "flight_time_s": float(T.sum()),
                        "tau_total_s": float(np.sum(it.tau_s)),
                        "path_length_m": float(segment_lengths(it.q_m).sum()),
                        "solve_time_s": float(it.solve_time_s),
                        "build_time_s": float(it.build_time_s),
                        "ipm_iterations": int(it.ipm_iterations),
                        "recovery": str(it.recovery),
                        "g": ""
                        if it.g is None
                        else ",".join(f"{x:.17g}" for x in np.asarray(it.g).ravel()),
                    }
                )
        df = pd.DataFrame(rows, columns=list(ITERATE_COLUMNS))
        return df.astype(
            {
                "Q_mbit": "float64",
                "iteration": "int64",
                "energy_j": "float64",
                "objective_j": "float64",
                "N": "int64",
                "coarsening": "int64",
                "ipm_iterations": "int64",
            }
        )

    # ------------------------------------------------------------------------ one case

    def case(self, case) -> CaseData:
        """The archived case ``case``: a case id (``"9e401d0da027"``), a pair
        ``(technique, Q)`` with Q [Mbit] (``("matching", 40)``), or a row of :attr:`results`
        (anything with a ``case_id`` item).  Raises KeyError naming what is not there."""
        if not isinstance(case, (str, tuple, list)) and hasattr(case, "__getitem__"):
            try:
                case = case["case_id"]
            except (KeyError, IndexError, TypeError):
                pass
        if isinstance(case, str):
            for c in self.cases:
                if c.case_id == case:
                    return c
            hit = [m for m in self.missing if m.case_id == case]
        elif isinstance(case, (tuple, list)) and len(case) == 2:
            technique, Q = case
            try:
                Q = float(Q)
            except (TypeError, ValueError):
                raise KeyError(f"study {self.name}: Q must be a number [Mbit], got {Q!r}") from None
            same = [c for c in self.cases if c.technique == technique and c.Q_mbit == Q]
            if len(same) > 1:
                per = (
                    "deployment"
                    if self.study.kind == "deployments"
                    else f"point of the sweep axes {', '.join(self.axes)}"
                )
                raise KeyError(
                    f"study {self.name}: {len(same)} cases are {technique} at Q = "
                    f"{Q:g} Mbit (one per {per}); give a case id or a row of "
                    f"results"
                )
            if same:
                return same[0]
            hit = [m for m in self.missing if m.technique == technique and m.Q_mbit == Q]
        else:
            raise KeyError(
                f"study {self.name}: a case is a case id or (technique, Q), got {case!r}"
            )
        if hit:
            raise KeyError(hit[0].line())
        have = ", ".join(f"{c.technique} Q={c.Q_mbit:g} ({c.case_id})" for c in self.cases)
        raise KeyError(f"study {self.name}: no case {case!r}; archived: {have or '(none)'}")

    def trajectory(self, case, iteration: int | None = None):
        """The path of one case, one row per segment (pandas DataFrame).

        ``case``: see :meth:`case`.  ``iteration``: None (default) for the result, else the
        SCA iterate of that number (0: the initial point).

        Columns: ``n`` the 0-based segment index (the paper's segment n + 1; its arrays are
        indexed from 1); ``x``, ``y`` [m] the segment's start q[n], where the paper evaluates
        the channel of segment n; ``x_end``, ``y_end`` [m] its end q[n+1] (the last row ends
        at q_F); ``T`` [s] its duration; ``V`` [m/s] the speed Delta_n / T_n
        (:func:`pipeline.model.power.speeds`: 0 where T_n = 0); ``tau_ue<k>`` [s] the time
        UE k is served; ``eta_ue<k>`` [s] the IRS reflection time towards UE k summed over
        the IRSs (NaN for the techniques without an IRS schedule, ``general`` and
        ``no_irs``).  ``attrs`` holds the study, case id, technique, Q, iteration, units and
        ``coarsening`` (> 1: an iterate of the coarse phase of ``solver.coarse_to_fine``,
        whose segments merge that many of the problem's: not a plan of the problem).
        """
        import pandas as pd

        c = self.case(case)
        if iteration is None:
            src = c.result
        else:
            if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)):
                raise KeyError(
                    f"{c.label()}: iteration {iteration!r}: expected an integer iteration number l"
                )
            found = [it for it in c.archive.records if it.iteration == int(iteration)]
            if not found:
                last = c.archive.records[-1].iteration if c.archive.records else None
                raise KeyError(f"{c.label()}: no iteration {iteration}; archived 0..{last}")
            src = found[0]
        q = np.asarray(src.q_m, float).reshape(-1, 2)
        T = np.asarray(src.T_s, float).ravel()
        N = T.size
        tau = np.asarray(src.tau_s, float).reshape(N, -1)
        df = pd.DataFrame(
            {
                "n": np.arange(N, dtype=np.int64),
                "x": q[:N, 0],
                "y": q[:N, 1],
                "x_end": q[1 : N + 1, 0],
                "y_end": q[1 : N + 1, 1],
                "T": T,
                "V": speeds(q, T),
            }
        )
        K_case = _case_K(
            c, len(self.study.scenario.q_U)
        )  # this case's own UEs (and eta's axes [N x W x K_case])
        for k in range(self.K):
            df[f"tau_ue{k + 1}"] = tau[:, k] if k < min(K_case, tau.shape[1]) else np.nan
        eta = None if src.eta_s is None else np.asarray(src.eta_s, float).reshape(N, -1, K_case)
        for k in range(self.K):
            df[f"eta_ue{k + 1}"] = (
                eta[:, :, k].sum(axis=1) if eta is not None and k < K_case else np.nan
            )
        df.attrs.update(
            {
                "study": self.name,
                "case_id": c.case_id,
                "technique": c.technique,
                "Q_mbit": float(c.Q_mbit),
                "iteration": int(c.result.iterations if iteration is None else iteration),
                "units": dict(TRAJECTORY_UNITS),
                "coarsening": 1 if iteration is None else int(src.coarsening),
            }
        )
        return df

    def trajectories(self):
        """Every case's result path in one long table: ``case_id``, ``technique``,
        ``Q_mbit`` [Mbit] and the columns of :meth:`trajectory`, one row per case and
        segment."""
        import pandas as pd

        frames = []
        for c in self.cases:
            t = self.trajectory(c.case_id)
            t.insert(0, "Q_mbit", float(c.Q_mbit))
            t.insert(0, "technique", c.technique)
            t.insert(0, "case_id", c.case_id)
            t.insert(0, "study", self.name)
            t.attrs = {}
            frames.append(t)
        if not frames:
            cols = [
                "study",
                "case_id",
                "technique",
                "Q_mbit",
                "n",
                "x",
                "y",
                "x_end",
                "y_end",
                "T",
                "V",
                *[f"tau_ue{k + 1}" for k in range(self.K)],
                *[f"eta_ue{k + 1}" for k in range(self.K)],
            ]
            return pd.DataFrame(columns=cols)
        return pd.concat(frames, ignore_index=True)

    def missing_line(self) -> str:
        """One line naming every case without a complete archive (empty if none)."""
        if not self.missing:
            return ""
        total = len(self.missing) + len(self.cases)
        if not self.cases:
            src = self.study.source
            if not src or Path(src).parent == Path(STUDIES_DIR):
                src = self.name  # a bundled study: its name is enough
            return (
                f"study {self.name}: none of its {total} archives is under "
                f"{self.out / self.name} (run the study first, e.g. python -m pipeline "
                f"run {src} --out {self.out})"
            )
        return (
            f"study {self.name}: {len(self.missing)} of {total} archives missing under "
            f"{self.out} (run the study first): "
            + "; ".join(f"{m.technique} Q={m.Q_mbit:g}: {m.reason}" for m in self.missing)
        )

    # -------------------------------------------------------------------------- export

    def export_folder(self) -> Path:
        """Where :meth:`export` writes: ``<out>/<study>/export``."""
        return self.out / self.name / EXPORT_DIR

    def export(self, fmt: str = "csv") -> list[Path]:
        """Write :attr:`results`, :attr:`iterates`, :meth:`trajectories` and :attr:`layouts`
        as ``results.<fmt>``, ``iterates.<fmt>``, ``trajectories.<fmt>``, ``layouts.<fmt>`` into
        :meth:`export_folder` (``fmt``: ``csv`` or ``parquet``; parquet needs pyarrow, see
        :func:`parquet_problem`), each atomically and only under ``out``
        (:mod:`pipeline.store.safeio`).  Returns the paths written."""
        from pipeline.store import safeio

        if fmt not in EXPORT_FORMATS:
            raise ValueError(f"export format {fmt!r}; expected one of {', '.join(EXPORT_FORMATS)}")
        if fmt == "parquet" and parquet_problem():
            raise ImportError(parquet_problem())
        folder = self.export_folder()
        tables = {
            "results": self.results,
            "iterates": self.iterates,
            "trajectories": self.trajectories(),
            "layouts": self.layouts,
        }
        written = []
        for name, df in tables.items():
            path = folder / f"{name}.{fmt}"
            if fmt == "csv":
                safeio.atomic_write_text(path, df.to_csv(index=False), root=self.out)
            else:
                with safeio.atomic_file(path, root=self.out) as fh:
                    df.to_parquet(fh, index=False)
            written.append(path)
        return written

    def __repr__(self) -> str:
        miss = f", {len(self.missing)} missing" if self.missing else ""
        return (
            f"<StudyTables {self.name!r}: {len(self.cases)} archived cases{miss}, "
            f"out={str(self.out)!r}>"
        )


def parquet_problem() -> str:
    """Why parquet cannot be written here (one line naming the package to install), or ""."""
    import importlib.util

    if importlib.util.find_spec("pyarrow") is None:
        return (
            "--format parquet needs the pyarrow package, which is not installed: "
            "pip install pyarrow (or pip install 'pipeline[parquet]'); --format csv needs "
            "nothing more"
        )
    return ""


def open_study(path_or_name: str, out="artifacts", allow_missing: bool = True) -> StudyTables:
    """Open the archives of an SCA or deployments study as tables (see the module docstring).

    Only reads.  A case is read from its study's folder, else from the same case id archived
    under another study's folder (:meth:`pipeline.store.casestore.CaseStore.archived`).

    Parameters
    ----------
    path_or_name : str
        A study name (``"fig7"``: a bundled study file) or the path of a study file
        (``"tests/reference/study.toml"``).
    out : str or path-like, default ``"artifacts"``
        The artifact root the study was run into (``--out`` of ``run``; its archives are
        ``<out>/<study>/*.mcap``).
    allow_missing : bool, default True
        List a case whose archive is absent or incomplete in ``.missing``; if False, raise
        an ArchiveError naming every such case instead.

    Returns
    -------
    StudyTables
        The verified archives of the study's cases as pandas tables: per case
        (``results``: E_tot [J], flight time [s], iterations, outcome, ...), per segment
        (``trajectory``: q [m], T [s], V [m/s], tau [s]), per SCA iterate (``iterates``).

    Raises
    ------
    pipeline.study.schema.ConfigError
        An unknown or invalid study, or a study of another kind (``rate``, ``map``: no SCA
        cases).
    pipeline.store.archive.ArchiveError
        An archive that fails verification (naming the file), or missing cases with
        ``allow_missing=False``.
    """
    study = load_study(str(path_or_name))
    if study.kind not in ("sca", "deployments"):
        raise ConfigError(
            f"{study.source or study.name}: kind = {study.kind!r} has no SCA "
            f"cases to read (a study of kind 'sca' or 'deployments' has)"
        )
    out = Path(out)
    data = ArchiveStore(out).study(study.name, study)
    rejected = [m for m in data.missing if m.rejected]
    if rejected:
        raise ArchiveError(rejected[0].line())
    tables = StudyTables(study.name, study, out, list(data.cases), list(data.missing))
    if tables.missing and not allow_missing:
        raise ArchiveError(tables.missing_line())
    return tables
