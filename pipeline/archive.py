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

Floats read back bit-identical; NaN and inf are strings (:mod:`pipeline.messages` holds the
codecs and the JSON schemas; :mod:`pipeline.provenance` the provenance record).

Schema versions: :data:`SCHEMA_VERSION` is stored in the ``case`` metadata.  Additions to a
message keep the version; renames or changed meaning bump it and add a reader for the old one
in :func:`_upgrade`.
"""
from __future__ import annotations

import json
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .messages import (RATE_FIELDS, TOPIC_ITERATE, TOPIC_RATE, TOPIC_RESULT, _SCHEMAS,  # noqa: F401
                       _dec_array, _dec_float, _iterate_from_message, _plain, _result_from_message,
                       dumps, iterate_message, result_message)
from .provenance import package_version, provenance  # noqa: F401  (the record the writer takes)
from .stage import Iterate, Result

SCHEMA_VERSION = 1
KNOWN_SCHEMA_VERSIONS = (1,)
PARTIAL_SUFFIX = ".partial"


#: channels a complete archive of each kind must contain
REQUIRED_TOPICS = {"sca": (TOPIC_ITERATE, TOPIC_RESULT), "rate": (TOPIC_RATE,)}


class ArchiveError(ValueError):
    """An archive cannot be used; the message is one line starting with the file's path."""


class ArchiveBusy(RuntimeError):
    """Another live process is writing this case (it holds the lock on ``NAME.partial``)."""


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


@contextmanager
def _opened(path: Path):
    """Open a complete archive and check it: not ``.partial``, present, with a summary, the
    three metadata records, a known schema version and the channels of its kind.  Yields
    ``(reader, meta, counts)`` (decoded metadata by name; message count by topic).  Any
    failure inside the ``with`` block, here or in the caller's decoding, becomes one
    :class:`ArchiveError` naming the file."""
    from mcap.reader import make_reader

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
            meta = {rec.name: _decode_meta(path, rec) for rec in reader.iter_metadata()}
            for name in ("case", "scenario", "provenance"):
                if name not in meta:
                    raise _fail(path, f"not a pipeline archive: metadata record {name!r} missing")
            version = meta["case"].get("schema_version")
            if version not in KNOWN_SCHEMA_VERSIONS:
                raise _fail(path, f"unknown archive schema version {version!r}; this reader knows "
                                  f"{', '.join(map(str, KNOWN_SCHEMA_VERSIONS))}")
            kind = meta["case"].get("kind", "sca")
            counts = {ch.topic: (summary.statistics.channel_message_counts.get(i, 0)
                                 if summary.statistics else 0)
                      for i, ch in summary.channels.items()}
            for topic in REQUIRED_TOPICS.get(kind, ()):
                if counts.get(topic, 0) == 0:
                    raise _fail(path, f"missing channel {topic} (archive kind {kind!r})")
            yield reader, meta, counts
    except ArchiveError:
        raise
    except Exception as e:  # mcap, zstd, struct, OS and JSON errors share no narrower base
        raise _fail(path, f"corrupt or truncated archive ({type(e).__name__}: {e})") from None


def read_archive(path: Path) -> Archive:
    """Read a complete archive.  Raises :class:`ArchiveError` (one line, naming the file) for a
    missing file, a ``.partial`` file, a truncated or corrupt file, a missing channel or an
    unknown schema version."""
    import pandas as pd

    path = Path(path)
    with _opened(path) as (reader, meta, counts):
        msgs: dict[str, list] = {t: [] for t in counts}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            msgs[channel.topic].append(json.loads(message.data))
    case = meta["case"]
    version = case["schema_version"]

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
    path = Path(path)
    with _opened(path) as (reader, meta, _counts):
        case = meta["case"]
        if case.get("kind", "sca") != "sca":
            return case, None
        msgs = [json.loads(m.data) for _s, _c, m in
                reader.iter_messages(topics=[TOPIC_RESULT], log_time_order=False)]
    version = case["schema_version"]
    if len(msgs) != 1:
        raise _fail(path, f"corrupt archive: {len(msgs)} results, expected 1")
    try:
        return case, _result_from_message(msgs[0])
    except (KeyError, ValueError, TypeError) as e:
        raise _fail(path, f"corrupt archive: the result does not match schema version {version} "
                          f"({type(e).__name__}: {e})") from None


def read_provenance(path: Path) -> dict:
    """The ``provenance`` metadata of a complete archive (summary only, no messages).
    Raises :class:`ArchiveError` like :func:`read_archive`."""
    path = Path(path)
    with _opened(path) as (_reader, meta, _counts):
        return meta["provenance"]
