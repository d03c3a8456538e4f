"""Integrity of an archive file: whole-file CRCs and a content digest (sha256).

Two layers, both checked on every read (:func:`pipeline.store.archive.read_archive` and the readers
built on it: the cache check of ``run``, ``list``, ``report``, ``replay``, ``diff``):

* **Every byte** (:func:`check_file_crcs`).  The writer enables MCAP's data-section CRC, so
  the ``DataEnd`` record holds the CRC-32 of every byte before it, and the ``Footer`` the
  CRC-32 of the summary section and of the footer's own offset fields.  Together with the two
  magic strings and the fixed footer layout, every byte of the file is covered, and CRC-32
  detects every single-bit error (and every burst of up to 32 bits).  A flipped bit anywhere
  is therefore rejected before anything is decoded.
* **The content** (:class:`ContentDigest`): sha256 over every metadata record (except the
  ``integrity`` record that stores the digest), every channel with its schema, and every
  message (topic, log and publish time, sequence, data).  It does not depend on how the records
  are laid out in chunks, so it identifies what an archive says, not how it is framed; it
  catches a file that was rewritten with consistent CRCs but other content.

Cost, measured on the Fig. 7 archives (36 files, 44 MB): the largest (matching, Q = 300 Mbit,
5.5 MB) takes 1.3 ms for the CRC-32 of every byte and 35 ms for the whole verification with
its result decoded (decompressing every chunk, sha256 of every record), against 300 ms to
decode all of it; a 0.6 MB archive 6 ms; all 36 in 0.37 s; the reference archives about 1 ms.
"""

from __future__ import annotations

import hashlib
import struct
import zlib

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_DATA_END = 0x0F
# Footer record: opcode u8, length u64 (= 20), summary_start u64, summary_offset_start u64,
# summary_crc u32; DataEnd record: opcode u8, length u64 (= 4), data_section_crc u32.
_FOOTER = struct.Struct("<BQQQI")
_DATA_END = struct.Struct("<BQI")

#: metadata record that stores the content digest (not itself covered by the digest)
INTEGRITY_RECORD = "integrity"
#: what the digest covers, stored beside it so that a reader of the raw file can tell
COVERS = (
    "sha256 over: every metadata record but 'integrity' (name, key, value), every "
    "channel (topic, message encoding, metadata, schema name, encoding and data) and every "
    "message (topic, log_time, publish_time, sequence, data), each length-prefixed, "
    "records sorted"
)


class IntegrityError(ValueError):
    """The file's bytes or content do not match its own checksums (one line, no path)."""


def check_file_crcs(buf: bytes) -> None:
    """Check that ``buf`` is one complete MCAP file whose every byte matches its CRCs.

    Raises :class:`IntegrityError` naming what failed: a magic string, the footer layout, the
    summary CRC (summary section and footer offsets), the DataEnd record or the data-section
    CRC (every byte from the leading magic to the DataEnd record).  A data-section CRC of 0
    means the writer did not compute one: such a file is not accepted either."""
    n = len(buf)
    if n < 2 * len(MCAP_MAGIC) + _FOOTER.size + _DATA_END.size:
        raise IntegrityError(f"file too short for an MCAP archive ({n} bytes)")
    if buf[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise IntegrityError("leading MCAP magic is damaged")
    if buf[-len(MCAP_MAGIC) :] != MCAP_MAGIC:
        raise IntegrityError("trailing MCAP magic is damaged (truncated or corrupt file)")
    f = n - len(MCAP_MAGIC) - _FOOTER.size
    op, length, summary_start, _offset_start, summary_crc = _FOOTER.unpack_from(buf, f)
    if op != _OP_FOOTER or length != _FOOTER.size - 9:
        raise IntegrityError("footer record is damaged")
    if not len(MCAP_MAGIC) + _DATA_END.size <= summary_start <= f:
        raise IntegrityError(f"footer points to a summary at byte {summary_start} of {n}")
    covered_end = f + _FOOTER.size - 4  # summary section + footer up to summary_crc
    if zlib.crc32(buf[summary_start:covered_end]) != summary_crc:
        raise IntegrityError("summary CRC mismatch (summary section or footer damaged)")
    d = summary_start - _DATA_END.size
    op, length, data_crc = _DATA_END.unpack_from(buf, d)
    if op != _OP_DATA_END or length != 4:
        raise IntegrityError("DataEnd record is damaged or not where the footer says")
    if data_crc == 0:
        raise IntegrityError("no data-section CRC (written without integrity checks)")
    if zlib.crc32(buf[:d]) != data_crc:
        raise IntegrityError("data-section CRC mismatch (a byte of the data section changed)")


def _framed(*fields) -> bytes:
    out = bytearray()
    for x in fields:
        b = x if isinstance(x, bytes) else str(x).encode()
        out += struct.pack("<Q", len(b)) + b
    return bytes(out)


class ContentDigest:
    """sha256 over an archive's content (see :data:`COVERS`).  The writer and the reader feed
    it the same records in any order; :meth:`hexdigest` sorts them first."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self.messages = 0

    def metadata(self, name: str, record: dict) -> None:
        if name == INTEGRITY_RECORD:
            return
        for k in sorted(record):
            self._parts.append(hashlib.sha256(_framed(b"M", name, k, record[k])).digest())

    def channel(
        self,
        topic: str,
        message_encoding: str,
        metadata: dict,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
    ) -> None:
        meta = "\0".join(f"{k}={metadata[k]}" for k in sorted(metadata))
        self._parts.append(
            hashlib.sha256(
                _framed(
                    b"C", topic, message_encoding, meta, schema_name, schema_encoding, schema_data
                )
            ).digest()
        )

    def message(
        self, topic: str, log_time: int, publish_time: int, sequence: int, data: bytes
    ) -> None:
        self.messages += 1
        self._parts.append(
            hashlib.sha256(_framed(b"m", topic, log_time, publish_time, sequence, data)).digest()
        )

    def hexdigest(self) -> str:
        h = hashlib.sha256()
        for p in sorted(self._parts):
            h.update(p)
        return h.hexdigest()
