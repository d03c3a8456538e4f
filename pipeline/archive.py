"""MCAP archive of one case: writer (an Observer) and reader (DESIGN.md section 3).

One file per case, zstd-compressed, JSON messages described by JSON schemas:

* metadata ``case`` (study, case id, technique, Q, kind, schema version), ``scenario`` (every
  resolved model value) and ``provenance`` (versions, git commit, platform, command line, UTC
  start time).  Every metadata *value* is a JSON document (so ``"3.5"``, ``"\\"fig7\\""``,
  ``"[10.0, 10.0, 10.0]"``); the reader decodes them.
* channel ``/sca/iterate``: one message per iteration (log_time = publish_time = iteration).
* channel ``/run/result``: one message (log_time = the last iteration number).
* channel ``/rate/curve``: the Fig. 2 data (log_time = 0).

Durability: the writer writes ``NAME.mcap.partial`` and finishes one chunk per iteration
(flushed to the OS, so a killed process leaves every finished iteration readable by a
recovering reader); :meth:`ArchiveWriter.finish` writes the summary, fsyncs and renames
atomically to ``NAME.mcap``.  A file without ``.partial`` is therefore always complete.

Floats: JSON numbers use Python's shortest round-trip ``repr``, so every finite float64 reads
back bit-identical (including ``-0.0``).  JSON has no NaN/inf: they are written as the strings
``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` (the schemas allow ``number | string``) and decoded
back to floats.  Arrays are nested lists of float64.

Schema versions: :data:`SCHEMA_VERSION` is stored in the ``case`` metadata.  Additions to a
message keep the version; renames or changed meaning bump it and add a reader for the old one
in :func:`_upgrade`.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata as _md
from pathlib import Path
from typing import Any

import numpy as np

from .stage import Iterate, Result

SCHEMA_VERSION = 1
KNOWN_SCHEMA_VERSIONS = (1,)
PARTIAL_SUFFIX = ".partial"

TOPIC_ITERATE = "/sca/iterate"
TOPIC_RESULT = "/run/result"
TOPIC_RATE = "/rate/curve"

#: channels a complete archive of each kind must contain
REQUIRED_TOPICS = {"sca": (TOPIC_ITERATE, TOPIC_RESULT), "rate": (TOPIC_RATE,)}


class ArchiveError(ValueError):
    """An archive cannot be used; the message is one line starting with the file's path."""


class ArchiveBusy(RuntimeError):
    """Another live process is writing this case (it holds the lock on ``NAME.partial``)."""


# ------------------------------------------------------------------------- JSON encoding

_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def _enc_float(x: float):
    x = float(x)
    if math.isfinite(x):
        return x
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def _enc_array(a) -> Any:
    """numpy array (any shape) -> nested lists of JSON numbers/strings; None stays None."""
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if np.all(np.isfinite(arr)):
        return arr.tolist()
    return _map_nested(arr.tolist(), _enc_float)


def _map_nested(x, f):
    if isinstance(x, list):
        return [_map_nested(v, f) for v in x]
    return f(x)


def _dec_float(x) -> float:
    if isinstance(x, str):
        if x not in _NONFINITE:
            raise ValueError(f"bad float token {x!r}")
        return _NONFINITE[x]
    if x is None:
        raise ValueError("null where a number was expected")
    return float(x)


def _dec_array(x) -> np.ndarray | None:
    if x is None:
        return None
    try:
        return np.asarray(x, dtype=np.float64)
    except (ValueError, TypeError):
        return np.asarray(_map_nested(x, _dec_float), dtype=np.float64)


def dumps(obj) -> str:
    """Canonical JSON: sorted keys, no spaces, repr floats, no NaN literals (they are strings)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _plain(x):
    """Scenario/option values -> JSON-safe (tuples -> lists, numpy -> Python, nonfinite -> str)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _enc_array(x)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return _enc_float(x)
    return x


# ------------------------------------------------------------------------------- schemas

_NUM = {"type": ["number", "string"], "description": "float64; 'NaN'/'Infinity'/'-Infinity' for non-finite"}


def _arr(desc: str, nullable: bool = False) -> dict:
    s = {"type": ["array", "null"] if nullable else "array", "items": {}, "description": desc}
    return s


ITERATE_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.sca_iterate",
    "description": "One SCA iteration; iteration 0 is the initial point (DESIGN.md 3)",
    "type": "object",
    "properties": {
        "iteration": {"type": "integer", "minimum": 0},
        "q_m": _arr("trajectory [(N+1) x 2] [m]"),
        "T_s": _arr("segment durations [N] [s]"),
        "tau_s": _arr("transmission time per segment and UE [N x K] [s]"),
        "eta_s": _arr("IRS-assisted time [N x W x K] [s] (matching only)", nullable=True),
        "A": _arr("rate slack [sqrt(Mbit)]", nullable=True),
        "objective_j": dict(_NUM, description="convex subproblem value [J] (NaN at iteration 0)"),
        "energy_j": dict(_NUM, description="E_tot of (q, T, tau) recomputed with P(V) [J]"),
        "solver_status": {"type": "string"},
        "solve_time_s": dict(_NUM, description="subproblem solve time [s] (ignored by diff)"),
        "build_time_s": dict(_NUM, description="subproblem build time [s] (ignored by diff)"),
    },
    "required": ["iteration", "q_m", "T_s", "tau_s", "eta_s", "A", "objective_j", "energy_j",
                 "solver_status", "solve_time_s", "build_time_s"],
}

RESULT_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.run_result",
    "description": "Final outcome of a case, judged on the original problem (DESIGN.md 3)",
    "type": "object",
    "properties": {
        "technique": {"type": "string"},
        "Q_mbit": _arr("data constraint per UE [K] [Mbit]"),
        "energy_j": dict(_NUM, description="E_tot [J]"),
        "q_m": _arr("trajectory [(N+1) x 2] [m]"),
        "T_s": _arr("segment durations [N] [s]"),
        "tau_s": _arr("[N x K] [s]"),
        "eta_s": _arr("[N x W x K] [s]", nullable=True),
        "data_mbit": _arr("delivered data per UE [K] [Mbit] (closed-form rate at q[n])"),
        "feasible": {"type": "boolean"},
        "converged": {"type": "boolean"},
        "iterations": {"type": "integer", "minimum": 0},
        "status": {"type": "string"},
        "wall_time_s": dict(_NUM, description="[s] (ignored by diff)"),
        "residuals": {"type": "object", "additionalProperties": _NUM,
                      "description": "worst violation per constraint of the original problem"},
    },
    "required": ["technique", "Q_mbit", "energy_j", "q_m", "T_s", "tau_s", "eta_s", "data_mbit",
                 "feasible", "converged", "iterations", "status", "wall_time_s"],
}

RATE_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "pipeline.rate_curve",
    "description": "Fig. 2: SISU expected rate along y = 0 (DESIGN.md 2-3)",
    "type": "object",
    "properties": {
        "uav_x_m": _arr("UAV x position [m]"),
        "closed_form_mbps": _arr("closed-form expected rate, the paper's E[C^2] [Mbit/s]"),
        "closed_form_exact_moment_mbps": _arr("closed form with the exact E[C^2] [Mbit/s]"),
        "monte_carlo_mbps": _arr("Monte Carlo mean rate [Mbit/s]"),
        "monte_carlo_stderr_mbps": _arr("standard error of the Monte Carlo mean [Mbit/s]"),
    },
    "required": ["uav_x_m", "closed_form_mbps", "closed_form_exact_moment_mbps",
                 "monte_carlo_mbps", "monte_carlo_stderr_mbps"],
}

_SCHEMAS = {TOPIC_ITERATE: ITERATE_SCHEMA, TOPIC_RESULT: RESULT_SCHEMA, TOPIC_RATE: RATE_SCHEMA}

RATE_FIELDS = tuple(RATE_SCHEMA["required"])


def iterate_message(it: Iterate) -> dict:
    return {
        "iteration": int(it.iteration),
        "q_m": _enc_array(it.q_m),
        "T_s": _enc_array(it.T_s),
        "tau_s": _enc_array(it.tau_s),
        "eta_s": _enc_array(it.eta_s),
        "A": _enc_array(it.A),
        "objective_j": _enc_float(it.objective_j),
        "energy_j": _enc_float(it.energy_j),
        "solver_status": str(it.solver_status),
        "solve_time_s": _enc_float(it.solve_time_s),
        "build_time_s": _enc_float(it.build_time_s),
    }


def result_message(res: Result) -> dict:
    return {
        "technique": str(res.technique),
        "Q_mbit": _enc_array(res.Q_mbit),
        "energy_j": _enc_float(res.energy_j),
        "q_m": _enc_array(res.q_m),
        "T_s": _enc_array(res.T_s),
        "tau_s": _enc_array(res.tau_s),
        "eta_s": _enc_array(res.eta_s),
        "data_mbit": _enc_array(res.data_mbit),
        "feasible": bool(res.feasible),
        "converged": bool(res.converged),
        "iterations": int(res.iterations),
        "status": str(res.status),
        "wall_time_s": _enc_float(res.wall_time_s),
        "residuals": {str(k): _enc_float(v) for k, v in (res.residuals or {}).items()},
    }


def _iterate_from_message(m: dict) -> Iterate:
    return Iterate(
        iteration=int(m["iteration"]), q_m=_dec_array(m["q_m"]), T_s=_dec_array(m["T_s"]),
        tau_s=_dec_array(m["tau_s"]), eta_s=_dec_array(m["eta_s"]), A=_dec_array(m["A"]),
        objective_j=_dec_float(m["objective_j"]), energy_j=_dec_float(m["energy_j"]),
        solver_status=str(m["solver_status"]), solve_time_s=_dec_float(m["solve_time_s"]),
        build_time_s=_dec_float(m["build_time_s"]))


def _result_from_message(m: dict) -> Result:
    return Result(
        technique=str(m["technique"]), Q_mbit=_dec_array(m["Q_mbit"]),
        energy_j=_dec_float(m["energy_j"]), q_m=_dec_array(m["q_m"]), T_s=_dec_array(m["T_s"]),
        tau_s=_dec_array(m["tau_s"]), eta_s=_dec_array(m["eta_s"]),
        data_mbit=_dec_array(m["data_mbit"]), feasible=bool(m["feasible"]),
        converged=bool(m["converged"]), iterations=int(m["iterations"]), status=str(m["status"]),
        wall_time_s=_dec_float(m["wall_time_s"]),
        residuals={k: _dec_float(v) for k, v in m.get("residuals", {}).items()})


# ---------------------------------------------------------------------------- provenance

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
_CODE_CACHE: list = []


def code_fingerprint() -> str:
    """sha256 (16 hex) of the sources that determine results (``_CODE_PATHS``).

    Kept in the provenance, not in the case id: ids stay stable across code versions so that
    ``diff`` can match the cases of an old and a new run, while the runner recomputes an
    archive whose fingerprint differs from the running code instead of serving it stale."""
    if not _CODE_CACHE:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for name in _CODE_PATHS:
            p = root / name
            for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
                h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
        _CODE_CACHE.append(h.hexdigest()[:16])
    return _CODE_CACHE[0]


def provenance(argv: list[str] | None = None, start: datetime | None = None) -> dict:
    """Provenance record of a run (DESIGN.md 3).  The git commit is looked up once per process."""
    if not _GIT_CACHE:
        _GIT_CACHE.append(_git_commit())
    return {
        "package": "pipeline",
        "package_version": package_version(),
        "git_commit": _GIT_CACHE[0],
        "code_fingerprint": code_fingerprint(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "cvxpy": _version("cvxpy"),
        "clarabel": _version("clarabel"),
        "rerun_sdk": _version("rerun-sdk"),
        "mcap": _version("mcap"),
        "platform": platform.platform(),
        "command_line": list(sys.argv if argv is None else argv),
        "utc_start": (start or datetime.now(timezone.utc)).isoformat(timespec="seconds"),
    }


# --------------------------------------------------------------------------------- writer

def partial_path(path: Path) -> Path:
    return Path(str(path) + PARTIAL_SUFFIX)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(str(d), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class ArchiveWriter:
    """Observer that writes one case to ``path`` (via ``path.partial``).

    ``case`` must hold ``study``, ``case_id``, ``technique``, ``Q_mbit`` (and may hold more);
    ``kind`` is ``"sca"`` (iterates + result) or ``"rate"`` (Fig. 2 curve).  The file is created
    in the constructor; :meth:`finish` makes it final; :meth:`abort` closes it and leaves the
    ``.partial`` behind (an interrupted or failed case).
    """

    def __init__(self, path: Path, case: dict, scenario: dict, provenance_: dict,
                 kind: str = "sca"):
        from mcap.writer import CompressionType, Writer
        from mcap.well_known import MessageEncoding, SchemaEncoding

        if kind not in REQUIRED_TOPICS:
            raise ValueError(f"archive kind {kind!r}; expected one of {sorted(REQUIRED_TOPICS)}")
        self.path = Path(path)
        self.kind = kind
        self.partial = partial_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Claim the case: an exclusive, non-blocking lock on the .partial.  The kernel drops
        # it when the writer dies (even by SIGKILL), so a stale .partial never blocks a rerun.
        fd = os.open(self.partial, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ArchiveBusy(f"{self.partial}: another process is writing this case") from None
        except ImportError:  # pragma: no cover - non-POSIX: no claim, still atomic rename
            pass
        os.ftruncate(fd, 0)
        self._fh = os.fdopen(fd, "wb")
        self._w = Writer(self._fh, compression=CompressionType.ZSTD, chunk_size=1 << 24)
        self._w.start(profile="", library=f"pipeline/{package_version()}")
        meta_case = dict(case, kind=kind, schema_version=SCHEMA_VERSION)
        for name, rec in (("case", meta_case), ("scenario", scenario), ("provenance", provenance_)):
            self._w.add_metadata(name, {str(k): dumps(_plain(v)) for k, v in rec.items()})
        self._channels = {}
        for topic in REQUIRED_TOPICS[kind]:
            sid = self._w.register_schema(_SCHEMAS[topic]["title"], SchemaEncoding.JSONSchema,
                                          dumps(_SCHEMAS[topic]).encode())
            self._channels[topic] = self._w.register_channel(
                topic, MessageEncoding.JSON, sid, metadata={"schema_version": str(SCHEMA_VERSION)})
        self._last_time = 0
        self._done = False
        self._w.flush()

    def _add(self, topic: str, t: int, msg: dict) -> None:
        if self._done:
            raise RuntimeError(f"{self.partial}: archive already closed")
        t = max(int(t), 0)
        self._w.add_message(self._channels[topic], log_time=t, publish_time=t,
                            data=dumps(msg).encode(), sequence=0)
        self._last_time = max(self._last_time, t)
        self._w.flush()  # one chunk per message, handed to the OS (survives kill -9)

    def on_iterate(self, it: Iterate) -> None:
        self._add(TOPIC_ITERATE, it.iteration, iterate_message(it))

    def on_result(self, res: Result) -> None:
        self._add(TOPIC_RESULT, max(self._last_time, int(res.iterations)), result_message(res))

    def on_rate_curve(self, curve: dict) -> None:
        """Fig. 2 data: ``curve`` maps each of :data:`RATE_FIELDS` to a 1-D array [m or
        Mbit/s]; extra keys (arrays or scalars) are stored too."""
        missing = [k for k in RATE_FIELDS if k not in curve]
        if missing:
            raise ValueError(f"rate curve lacks {', '.join(missing)}")
        self._add(TOPIC_RATE, 0, _plain(dict(curve)))

    def finish(self) -> Path:
        """Write the summary, fsync, rename ``NAME.partial`` -> ``NAME``; returns the final path."""
        self._w.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        self._done = True
        os.replace(self.partial, self.path)
        _fsync_dir(self.path.parent)
        return self.path

    def abort(self) -> None:
        """Close without finishing: the ``.partial`` stays (interrupted or failed case)."""
        if self._done:
            return
        self._done = True
        try:
            self._fh.flush()
            self._fh.close()
        except OSError:
            pass


# --------------------------------------------------------------------------------- reader

@dataclass
class Archive:
    """A complete archive read back.  ``iterates``: one row per iteration, array columns hold
    numpy arrays (object dtype), scalar columns are float64/int/str.  ``result`` is a
    :class:`pipeline.stage.Result`; ``rate_curve`` a DataFrame (Fig. 2 archives)."""

    path: Path
    case: dict
    scenario: dict
    provenance: dict
    iterates: Any = None  # pandas.DataFrame
    result: Result | None = None
    rate_curve: Any = None  # pandas.DataFrame of the array fields of /rate/curve
    rate_info: dict = field(default_factory=dict)  # its scalar fields (p_U, draws, seed, ...)
    topics: dict = field(default_factory=dict)  # topic -> message count

    records: list = field(default_factory=list, repr=False)  # the iterates as Iterate objects

    @property
    def case_id(self) -> str:
        return str(self.case.get("case_id"))

_ITERATE_COLS = ("iteration", "q_m", "T_s", "tau_s", "eta_s", "A", "objective_j", "energy_j",
                 "solver_status", "solve_time_s", "build_time_s")


def _fail(path: Path, why: str) -> ArchiveError:
    return ArchiveError(f"{path}: {why}")


def _decode_meta(path: Path, rec) -> dict:
    out = {}
    for k, v in rec.metadata.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError as e:
            raise _fail(path, f"corrupt archive: metadata {rec.name}.{k} is not JSON ({e})") from None
    return out


def iterates_frame(iterates: list[Iterate]):
    """DataFrame of iterates, one row per iteration (array cells are numpy arrays)."""
    import pandas as pd

    rows = [{k: getattr(it, k) for k in _ITERATE_COLS} for it in iterates]
    df = pd.DataFrame(rows, columns=list(_ITERATE_COLS))
    if len(df):
        for c in ("objective_j", "energy_j", "solve_time_s", "build_time_s"):
            df[c] = df[c].astype("float64")
        df["iteration"] = df["iteration"].astype("int64")
    return df


def read_archive(path: Path) -> Archive:
    """Read a complete archive.  Raises :class:`ArchiveError` (one line, naming the file) for a
    missing file, a ``.partial`` file, a truncated or corrupt file, a missing channel or an
    unknown schema version."""
    import pandas as pd
    from mcap.reader import make_reader

    path = Path(path)
    if str(path).endswith(PARTIAL_SUFFIX):
        raise _fail(path, "incomplete archive (.partial): its run was interrupted or failed; "
                          "run the study again to redo this case")
    if not path.is_file():
        if partial_path(path).is_file():
            raise _fail(path, "incomplete archive: only the .partial exists (interrupted run)")
        raise _fail(path, "no such archive")
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise _fail(path, "corrupt or truncated archive: no summary section")
            meta = {}
            for rec in reader.iter_metadata():
                meta[rec.name] = _decode_meta(path, rec)
            for name in ("case", "scenario", "provenance"):
                if name not in meta:
                    raise _fail(path, f"not a pipeline archive: metadata record {name!r} missing")
            case = meta["case"]
            version = case.get("schema_version")
            if version not in KNOWN_SCHEMA_VERSIONS:
                raise _fail(path, f"unknown archive schema version {version!r}; this reader knows "
                                  f"{', '.join(map(str, KNOWN_SCHEMA_VERSIONS))}")
            kind = case.get("kind", "sca")
            counts = {}
            for ch_id, ch in summary.channels.items():
                n = summary.statistics.channel_message_counts.get(ch_id, 0) if summary.statistics else 0
                counts[ch.topic] = n
            for topic in REQUIRED_TOPICS.get(kind, ()):
                if counts.get(topic, 0) == 0:
                    raise _fail(path, f"missing channel {topic} (archive kind {kind!r})")
            msgs: dict[str, list] = {t: [] for t in counts}
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                msgs[channel.topic].append(json.loads(message.data))
    except ArchiveError:
        raise
    except Exception as e:  # mcap, zstd, struct, OS and JSON errors share no narrower base
        raise _fail(path, f"corrupt or truncated archive ({type(e).__name__}: {e})") from None

    arch = Archive(path=path, case=case, scenario=meta["scenario"], provenance=meta["provenance"],
                   topics=counts)
    try:
        arch = _upgrade(arch, version)
        if TOPIC_ITERATE in msgs:
            its = sorted((_iterate_from_message(m) for m in msgs[TOPIC_ITERATE]),
                         key=lambda it: it.iteration)
            arch.records = its
            arch.iterates = iterates_frame(its)
        if msgs.get(TOPIC_RESULT):
            if len(msgs[TOPIC_RESULT]) != 1:
                raise _fail(path, f"corrupt archive: {len(msgs[TOPIC_RESULT])} results, expected 1")
            arch.result = _result_from_message(msgs[TOPIC_RESULT][0])
        if msgs.get(TOPIC_RATE):
            m = msgs[TOPIC_RATE][-1]
            arch.rate_curve = pd.DataFrame({k: _dec_array(v) for k, v in m.items()
                                            if isinstance(v, list)})
            arch.rate_info = {k: (_dec_float(v) if isinstance(v, (str, float)) else v)
                              for k, v in m.items() if not isinstance(v, list)}
    except ArchiveError:
        raise
    except (KeyError, ValueError, TypeError) as e:
        raise _fail(path, f"corrupt archive: a message does not match schema version {version} "
                          f"({type(e).__name__}: {e})") from None
    return arch


def _upgrade(arch: Archive, version: int) -> Archive:
    """Hook for readers of older schema versions (none yet: version 1 is the first)."""
    return arch


def read_iterates(path: Path) -> list[Iterate]:
    """The iterates of a complete archive as :class:`Iterate` records, in iteration order."""
    return read_archive(path).records


def read_result(path: Path) -> tuple[dict, Result | None]:
    """The ``case`` metadata and the ``/run/result`` of a complete archive, without decoding
    the iterates (milliseconds instead of seconds for a 50-iteration case; the runner uses it
    to summarise cached cases).  ``Result`` is None for a rate archive.  Raises
    :class:`ArchiveError` like :func:`read_archive` (partial, missing, corrupt, unknown
    version, missing channel)."""
    from mcap.reader import make_reader

    path = Path(path)
    if str(path).endswith(PARTIAL_SUFFIX) or not path.is_file():
        read_archive(path)  # raises the same one-line error
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise _fail(path, "corrupt or truncated archive: no summary section")
            case = None
            for rec in reader.iter_metadata():
                if rec.name == "case":
                    case = _decode_meta(path, rec)
            if case is None:
                raise _fail(path, "not a pipeline archive: metadata record 'case' missing")
            version = case.get("schema_version")
            if version not in KNOWN_SCHEMA_VERSIONS:
                raise _fail(path, f"unknown archive schema version {version!r}; this reader knows "
                                  f"{', '.join(map(str, KNOWN_SCHEMA_VERSIONS))}")
            kind = case.get("kind", "sca")
            counts = {ch.topic: (summary.statistics.channel_message_counts.get(i, 0)
                                 if summary.statistics else 0)
                      for i, ch in summary.channels.items()}
            for topic in REQUIRED_TOPICS.get(kind, ()):
                if counts.get(topic, 0) == 0:
                    raise _fail(path, f"missing channel {topic} (archive kind {kind!r})")
            if kind != "sca":
                return case, None
            msgs = [json.loads(m.data) for _s, _c, m in
                    reader.iter_messages(topics=[TOPIC_RESULT], log_time_order=False)]
    except ArchiveError:
        raise
    except Exception as e:  # mcap, zstd, struct, OS and JSON errors share no narrower base
        raise _fail(path, f"corrupt or truncated archive ({type(e).__name__}: {e})") from None
    if len(msgs) != 1:
        raise _fail(path, f"corrupt archive: {len(msgs)} results, expected 1")
    try:
        return case, _result_from_message(msgs[0])
    except (KeyError, ValueError, TypeError) as e:
        raise _fail(path, f"corrupt archive: the result does not match schema version {version} "
                          f"({type(e).__name__}: {e})") from None


def read_provenance(path: Path) -> dict:
    """The ``provenance`` metadata of an archive ({} if it has none); cheap (summary only).
    Raises :class:`ArchiveError` for a file that is not a readable MCAP."""
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            for rec in make_reader(fh).iter_metadata():
                if rec.name == "provenance":
                    return _decode_meta(path, rec)
    except ArchiveError:
        raise
    except Exception as e:  # mcap, zstd, struct and OS errors share no narrower base
        raise _fail(path, f"corrupt or truncated archive ({type(e).__name__}: {e})") from None
    return {}
