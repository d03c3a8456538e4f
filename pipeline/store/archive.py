"""MCAP archive of one case: writer (an Observer) and reader (docs/design.md section 3).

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

Floats read back bit-identical; NaN and inf are strings (:mod:`pipeline.store.messages` holds the
codecs and the JSON schemas; :mod:`pipeline.store.provenance` the provenance record).

Schema versions: :data:`SCHEMA_VERSION` is stored in the ``case`` metadata.  Additions to a
message keep the version; renames or changed meaning bump it and add a reader for the old one
to :func:`read_archive` (none today: version 1 carried no checksums and is refused).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson

from pipeline.store import safeio
from pipeline.store.integrity import (
    COVERS,
    INTEGRITY_RECORD,
    ContentDigest,
    IntegrityError,
    check_file_crcs,
)
from pipeline.store.messages import (
    RATE_FIELDS,
    SCHEMAS,
    TOPIC_ITERATE,
    TOPIC_RATE,
    TOPIC_RESULT,
    TOPIC_VERIFY,
    dec_array,
    dec_float,
    iterate_from_message,
    iterate_message,
    result_from_message,
    result_message,
    verification_from_message,
)
from pipeline.store.provenance import package_version, provenance  # noqa: F401  (the record the writer takes)
from pipeline.study.jsonvalues import dumps, plain
from pipeline.study.stage import Iterate, Result

#: 2: whole-file CRCs and the ``integrity`` record (version 1 archives carry neither and are
#: refused: nothing proves what they hold; the runner recomputes them)
SCHEMA_VERSION = 2
KNOWN_SCHEMA_VERSIONS = (2,)
PARTIAL_SUFFIX = ".partial"


#: channels a complete archive of each kind must contain
REQUIRED_TOPICS = {
    "sca": (TOPIC_ITERATE, TOPIC_RESULT),
    "rate": (TOPIC_RATE,),
    "verify": (TOPIC_VERIFY,),
}


class ArchiveError(ValueError):
    """An archive cannot be used; the message is one line starting with the file's path."""


class ArchiveBusy(RuntimeError):
    """Another live process is writing this case (it holds the lock on ``NAME.partial``)."""


# --------------------------------------------------------------------------------- writer


def partial_path(path: Path) -> Path:
    return Path(str(path) + PARTIAL_SUFFIX)


def _open_partial(partial: Path) -> int:
    """Open ``NAME.partial`` for writing, empty, and claim it: an exclusive, non-blocking
    ``flock`` (:func:`pipeline.store.safeio.open_locked`), which the kernel drops when the writer
    dies, so a stale ``.partial`` never blocks a rerun.  Raises :class:`ArchiveBusy` if a live
    writer holds it.  A symlink, a non-regular file or a file with another hard link at the
    name is replaced; a stale ``.partial`` of a killed run is reused."""
    try:
        fd = safeio.open_locked(partial, private=True)
    except BlockingIOError:
        raise ArchiveBusy(f"{partial}: another process is writing this case") from None
    os.ftruncate(fd, 0)
    return fd


class ArchiveWriter:
    """Observer that writes one case to ``path`` (via ``path.partial``).

    ``case`` must hold ``study``, ``case_id``, ``technique``, ``Q_mbit`` (and may hold more);
    ``kind`` is ``"sca"`` (iterates + result) or ``"rate"`` (Fig. 2 curve).  The file is created
    in the constructor; :meth:`finish` makes it final; :meth:`abort` closes it and leaves the
    ``.partial`` behind (an interrupted or failed case).  ``root``: the artifact root; the
    archive's folder must resolve inside it (:func:`pipeline.store.safeio.ensure_dir`).
    """

    def __init__(
        self,
        path: Path,
        case: dict,
        scenario: dict,
        provenance_: dict,
        kind: str = "sca",
        root: Path | None = None,
    ):
        from mcap.well_known import MessageEncoding, SchemaEncoding
        from mcap.writer import CompressionType, Writer

        if kind not in REQUIRED_TOPICS:
            raise ValueError(f"archive kind {kind!r}; expected one of {sorted(REQUIRED_TOPICS)}")
        self.path = Path(path)
        self.kind = kind
        self.partial = partial_path(self.path)
        safeio.check_target(self.path, root)
        self._fh = os.fdopen(_open_partial(self.partial), "wb")
        try:
            # enable_data_crcs: the DataEnd record gets the CRC-32 of the data section, so that
            # every byte of the file is covered by a CRC (pipeline.store.integrity.check_file_crcs)
            self._w = Writer(
                self._fh,
                compression=CompressionType.ZSTD,
                chunk_size=1 << 24,
                enable_crcs=True,
                enable_data_crcs=True,
            )
            self._w.start(profile="", library=f"pipeline/{package_version()}")
            self._digest = ContentDigest()
            meta_case = dict(case, kind=kind, schema_version=SCHEMA_VERSION)
            for name, rec in (
                ("case", meta_case),
                ("scenario", scenario),
                ("provenance", provenance_),
            ):
                record = {str(k): dumps(plain(v)) for k, v in rec.items()}
                self._w.add_metadata(name, record)
                self._digest.metadata(name, record)
            self._channels = {}
            for topic in REQUIRED_TOPICS[kind]:
                title, schema = SCHEMAS[topic]["title"], dumps(SCHEMAS[topic]).encode()
                sid = self._w.register_schema(title, SchemaEncoding.JSONSchema, schema)
                ch_meta = {"schema_version": str(SCHEMA_VERSION)}
                self._channels[topic] = self._w.register_channel(
                    topic, MessageEncoding.JSON, sid, metadata=ch_meta
                )
                self._digest.channel(
                    topic, MessageEncoding.JSON, ch_meta, title, SchemaEncoding.JSONSchema, schema
                )
            self._last_time = 0
            self._done = False
            self._w.flush()
        except OSError as e:  # a full disk: no half-written header is left
            self._discard()
            raise safeio.named(e, self.partial) from None

    def _discard(self) -> None:
        """Close and remove the ``.partial`` (its writer could not even start)."""
        try:
            self._fh.close()
        except OSError:
            pass
        try:
            os.unlink(self.partial)
        except OSError:
            pass

    def _add(self, topic: str, t: int, msg: dict) -> None:
        if self._done:
            raise RuntimeError(f"{self.partial}: archive already closed")
        t = max(int(t), 0)
        data = dumps(msg).encode()
        self._w.add_message(
            self._channels[topic], log_time=t, publish_time=t, data=data, sequence=0
        )
        self._digest.message(topic, t, t, 0, data)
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
        self._add(TOPIC_RATE, 0, plain(dict(curve)))

    def on_verification(self, message: dict) -> None:
        """The one ``/verify/delivered`` message of a verification archive
        (:func:`pipeline.store.messages.verification_message`)."""
        self._add(TOPIC_VERIFY, 0, message)

    def finish(self) -> Path:
        """Write the content digest and the summary, fsync, rename ``NAME.partial`` -> ``NAME``;
        returns the final path."""
        if self._done:
            raise RuntimeError(f"{self.partial}: archive already closed")
        self._w.add_metadata(
            INTEGRITY_RECORD,
            {
                "algorithm": dumps("sha256"),
                "sha256": dumps(self._digest.hexdigest()),
                "messages": dumps(self._digest.messages),
                "covers": dumps(COVERS),
            },
        )
        self._w.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        self._done = True
        os.replace(self.partial, self.path)
        safeio.fsync_dir(self.path.parent)
        return self.path

    def on_start(self) -> None:
        """The :class:`pipeline.study.stage.Observer` start: the file exists from the
        constructor."""

    def close(self, completed: bool) -> None:
        """The :class:`pipeline.study.stage.Observer` end: :meth:`finish` if ``completed``, else
        :meth:`abort`."""
        if completed:
            self.finish()
        else:
            self.abort()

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
    :class:`pipeline.study.stage.Result`; ``rate_curve`` a DataFrame (Fig. 2 archives)."""

    path: Path
    case: dict
    scenario: dict
    provenance: dict
    iterates: Any = None  # pandas.DataFrame
    result: Result | None = None
    rate_curve: Any = None  # pandas.DataFrame of the array fields of /rate/curve
    rate_info: dict = field(default_factory=dict)  # its scalar fields (p_U, draws, seed, ...)
    verification: dict | None = None  # /verify/delivered decoded (verification archives)
    integrity: dict = field(default_factory=dict)  # the integrity record (its sha256 digest)
    topics: dict = field(default_factory=dict)  # topic -> message count

    records: list = field(default_factory=list, repr=False)  # the iterates as Iterate objects

    @property
    def case_id(self) -> str:
        return str(self.case.get("case_id"))


#: the columns of :func:`iterates_frame`: the fields of the iterate message, in its schema's
#: order (pipeline/store/messages.py)
_ITERATE_COLS = tuple(SCHEMAS[TOPIC_ITERATE]["properties"])


def _fail(path: Path, why: str) -> ArchiveError:
    return ArchiveError(f"{path}: {why}")


def _decode_meta(path: Path, rec) -> dict:
    out = {}
    for k, v in rec.metadata.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError as e:
            raise _fail(
                path, f"corrupt archive: metadata {rec.name}.{k} is not JSON ({e})"
            ) from None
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


class ArchiveMismatch(ArchiveError):
    """An intact archive that is not the case its file name (or its own metadata) says."""


@dataclass
class _Verified:
    """An archive file whose bytes, content digest and identity were all checked."""

    meta: dict  # decoded metadata by record name
    messages: dict  # topic -> list of raw message data (bytes), in file order
    counts: dict  # topic -> message count


#: no archive of this pipeline is larger [bytes]: one at the problem-size limits (20,000
#: segments, 100 iterations; README, Limits) is about 200 MB (estimated from 5.5 MB for the
#: largest Fig. 7 case, N = 328, 56 iterations); a larger file is refused unread, so that a
#: huge (or sparse) file at an archive's name is rejected instead of exhausting memory
ARCHIVE_MAX_BYTES = 2 * 2**30


def _check_size(path: Path, size: int) -> None:
    """:class:`ArchiveError` for an archive of ``size`` bytes beyond :data:`ARCHIVE_MAX_BYTES`."""
    if size > ARCHIVE_MAX_BYTES:
        raise _fail(
            path,
            f"corrupt archive: {size:,} bytes, more than any archive of this "
            f"pipeline ({ARCHIVE_MAX_BYTES:,} bytes at most)",
        )


def _read_bytes(path: Path) -> bytes:
    try:
        _check_size(path, path.stat().st_size)
        return path.read_bytes()
    except OSError as e:
        raise _fail(path, f"cannot read the archive ({e.strerror or type(e).__name__})") from None
    except MemoryError:
        raise _fail(path, "cannot read the archive (out of memory)") from None


def _verified(path: Path, check_identity: bool = True, data: bytes | None = None) -> _Verified:
    """Read ``path`` once and prove what it is, or raise :class:`ArchiveError` (one line,
    naming the file).  ``data``: the archive's bytes, checked as if they were the file at
    ``path`` (an archive a worker sent, before it is written there); step 1 is then skipped:

    1. not a ``.partial``, present;
    2. every byte matches the file's CRCs (:func:`pipeline.store.integrity.check_file_crcs`);
    3. the ``case``, ``scenario``, ``provenance`` and ``integrity`` metadata records, a known
       schema version, and the channels of its kind;
    4. the content digest recomputed from every metadata record, channel and message equals the
       stored one, as does the message count;
    5. with ``check_identity`` (every reader that serves a result): the id in the file name,
       the stored id and the id recomputed from its metadata are equal
       (:func:`pipeline.study.cases.identity_problem`; :class:`ArchiveMismatch` otherwise).
    """
    import io

    from mcap.reader import make_reader

    from pipeline.study.cases import identity_problem

    if data is not None:
        _check_size(path, len(data))
        buf = data
    elif str(path).endswith(PARTIAL_SUFFIX):
        raise _fail(
            path,
            "incomplete archive (.partial): its run was interrupted or failed; "
            "run the study again to redo this case",
        )
    elif not path.is_file():
        if partial_path(path).is_file():
            raise _fail(path, "incomplete archive: only the .partial exists (interrupted run)")
        raise _fail(path, "no such archive")
    else:
        buf = _read_bytes(path)
    try:
        check_file_crcs(buf)
    except IntegrityError as e:
        raise _fail(path, f"corrupt archive: {e}") from None
    try:
        reader = make_reader(io.BytesIO(buf), validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise _fail(path, "corrupt or truncated archive: no summary section")
        digest = ContentDigest()
        raw_meta = {}
        for rec in reader.iter_metadata():
            if rec.name in raw_meta:
                raise _fail(path, f"corrupt archive: metadata record {rec.name!r} appears twice")
            raw_meta[rec.name] = rec
            digest.metadata(rec.name, rec.metadata)
        for name in ("case", "scenario", "provenance"):
            if name not in raw_meta:
                raise _fail(path, f"not a pipeline archive: metadata record {name!r} missing")
        meta = {name: _decode_meta(path, rec) for name, rec in raw_meta.items()}
        version = meta["case"].get("schema_version")
        if version not in KNOWN_SCHEMA_VERSIONS:
            old = (
                " (written before archives carried checksums; recompute it)" if version == 1 else ""
            )
            raise _fail(
                path,
                f"unknown archive schema version {version!r}; this reader knows "
                f"{', '.join(map(str, KNOWN_SCHEMA_VERSIONS))}{old}",
            )
        if INTEGRITY_RECORD not in meta:
            raise _fail(path, "corrupt archive: no integrity record (content digest)")
        for ch in summary.channels.values():
            sc = summary.schemas.get(ch.schema_id)
            if sc is None:
                raise _fail(path, f"corrupt archive: channel {ch.topic} has no schema")
            digest.channel(
                ch.topic,
                ch.message_encoding,
                dict(ch.metadata),
                sc.name,
                sc.encoding,
                bytes(sc.data),
            )
        messages: dict[str, list] = {ch.topic: [] for ch in summary.channels.values()}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            digest.message(
                channel.topic,
                message.log_time,
                message.publish_time,
                message.sequence,
                bytes(message.data),
            )
            messages[channel.topic].append(message.data)
    except ArchiveError:
        raise
    except Exception as e:  # mcap, zstd, struct and JSON errors share no narrower base
        raise _fail(path, f"corrupt or truncated archive ({type(e).__name__}: {e})") from None
    integ = meta[INTEGRITY_RECORD]
    if integ.get("sha256") != digest.hexdigest() or integ.get("messages") != digest.messages:
        raise _fail(path, "corrupt archive: its content does not match its sha256 digest")
    counts = {t: len(m) for t, m in messages.items()}
    kind = meta["case"].get("kind", "sca")
    for topic in REQUIRED_TOPICS.get(kind, ()):
        if counts.get(topic, 0) == 0:
            raise _fail(path, f"missing channel {topic} (archive kind {kind!r})")
    if check_identity:
        why = identity_problem(path, meta["case"], meta["scenario"], meta["provenance"])
        if why is not None:
            raise ArchiveMismatch(f"{path}: {why}")
    return _Verified(meta, messages, counts)


def read_archive(path: Path, check_identity: bool = True) -> Archive:
    """Read a complete, verified archive (see :func:`_verified` for what is checked).  Raises
    :class:`ArchiveError` (one line, naming the file) for a missing file, a ``.partial`` file,
    a truncated or corrupt file, a missing channel, an unknown schema version, and
    (:class:`ArchiveMismatch`) an archive that is not the case its name says.
    ``check_identity=False`` is for archives outside a study folder (tests of the container)."""
    import pandas as pd

    path = Path(path)
    v = _verified(path, check_identity)
    case = v.meta["case"]
    version = case["schema_version"]
    arch = Archive(
        path=path,
        case=case,
        scenario=v.meta["scenario"],
        provenance=v.meta["provenance"],
        topics=v.counts,
        integrity=v.meta[INTEGRITY_RECORD],
    )
    try:
        msgs = {t: [orjson.loads(d) for d in ds] for t, ds in v.messages.items()}
        if TOPIC_ITERATE in msgs:
            its = sorted(
                (iterate_from_message(m) for m in msgs[TOPIC_ITERATE]), key=lambda it: it.iteration
            )
            arch.records = its
            arch.iterates = iterates_frame(its)
        if msgs.get(TOPIC_RESULT):
            if len(msgs[TOPIC_RESULT]) != 1:
                raise _fail(path, f"corrupt archive: {len(msgs[TOPIC_RESULT])} results, expected 1")
            arch.result = result_from_message(msgs[TOPIC_RESULT][0])
        if msgs.get(TOPIC_RATE):
            m = msgs[TOPIC_RATE][-1]
            arch.rate_curve = pd.DataFrame(
                {k: dec_array(v) for k, v in m.items() if isinstance(v, list)}
            )
            arch.rate_info = {
                k: (dec_float(v) if isinstance(v, (str, float)) else v)
                for k, v in m.items()
                if not isinstance(v, list)
            }
        if msgs.get(TOPIC_VERIFY):
            if len(msgs[TOPIC_VERIFY]) != 1:
                raise _fail(
                    path, f"corrupt archive: {len(msgs[TOPIC_VERIFY])} verifications, expected 1"
                )
            arch.verification = verification_from_message(msgs[TOPIC_VERIFY][0])
    except ArchiveError:
        raise
    except (KeyError, ValueError, TypeError) as e:
        raise _fail(
            path,
            f"corrupt archive: a message does not match schema version {version} "
            f"({type(e).__name__}: {e})",
        ) from None
    return arch


def read_verified(path: Path, data: bytes | None = None) -> tuple[dict, Result | None]:
    """One verified pass (:func:`_verified`: bytes, content digest, identity) that returns the
    decoded metadata by record name and the ``/run/result`` (None for a rate archive), without
    decoding the iterates.  The runner's cache check and ``list`` use it, so that a reused
    archive is read and verified once.  ``data``: the bytes of an archive to be written at
    ``path`` (what a worker sent), verified as that file before anything is written."""
    path = Path(path)
    v = _verified(path, data=data)
    case = v.meta["case"]
    if case.get("kind", "sca") != "sca":
        return v.meta, None
    msgs = v.messages.get(TOPIC_RESULT, [])
    version = case["schema_version"]
    if len(msgs) != 1:
        raise _fail(path, f"corrupt archive: {len(msgs)} results, expected 1")
    try:
        return v.meta, result_from_message(orjson.loads(msgs[0]))
    except (KeyError, ValueError, TypeError) as e:
        raise _fail(
            path,
            f"corrupt archive: the result does not match schema version {version} "
            f"({type(e).__name__}: {e})",
        ) from None
