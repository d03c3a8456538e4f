"""The case store: every archived case under one artifact root ``--out``, found by case id.

A case's archive is ``<out>/<study>/<technique>_Q<Q>_<case id>.mcap`` (:meth:`Case.path`);
one case id can be archived under several study folders (fig7's cases are Figs. 3-6's).  The
store is the one place that finds a case wherever it is archived, verifies it, links it into
another study's folder, and claims a case id before it is computed, for the runner, the
sweep, the executor, ``verify``, the report and the notebook API.

- :meth:`CaseStore.places`: where an archive of a case may be, its own study folder first.
- :meth:`CaseStore.checked` / :meth:`CaseStore.is_current`: a verified archive of the
  running code (every byte, content digest, case id; same code fingerprint).
- :meth:`CaseStore.find`: a current archive of a case, here or in another study folder.
- :meth:`CaseStore.reuse`: that archive, hard-linked into the case's own folder.
- :meth:`CaseStore.obtain`: reuse, else the claim to compute it, else busy.
- :meth:`CaseStore.share`: a finished archive linked into another case's folder (one id
  in two studies of one sweep).
- :meth:`CaseStore.archived`: a complete archive of the case for reading (any code
  version): the report's and the API's look-up.
"""

from __future__ import annotations

import os
import stat
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.store import archive as _archive
from pipeline.store import provenance as _provenance
from pipeline.store import safeio
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case
from pipeline.study.stage import Result

#: folder under ``out`` of the per-case claim locks (hidden: not a study)
CLAIMS_DIR = ".claims"
#: the run log of a study folder, ``<out>/<study>/run.json``, written by every ``run``
RUN_LOG = "run.json"
#: suffix of an archive that failed verification, moved aside so that it is never served
REJECTED_SUFFIX = ".rejected"


@dataclass(frozen=True)
class Found:
    """A finished archive of a case in its own study folder.

    ``path``: the archive; ``result``: its Result (None for a rate curve); ``obtained``:
    ``archived`` (it was there) or ``linked`` (brought from another study folder);
    ``origin``: "" or e.g. "linked from fig7"."""

    path: Path
    result: Result | None
    obtained: str = _outcomes.ARCHIVED
    origin: str = ""


@dataclass(frozen=True)
class Busy:
    """Another process holds the claim of the case (``message``: one line saying so)."""

    message: str


class Claim:
    """Exclusive claim of one case id under ``out`` (``<out>/.claims/<case id>.lock``, an
    ``flock``; a reliability search claims a verification by its file stem the same way):
    whoever holds it computes the case; the kernel releases it when the holder
    dies, even by SIGKILL.  Lock files are never deleted (deleting one that another process
    waits on would let a third process claim a fresh file).  Raises
    :class:`pipeline.store.archive.ArchiveBusy` if ``wait`` is False and it is held."""

    def __init__(self, out: Path, case_id: str, wait: bool):
        d = safeio.ensure_dir(Path(out) / CLAIMS_DIR, out)
        try:
            self.fd = safeio.open_locked(d / f"{case_id}.lock", wait=wait)
        except BlockingIOError:
            raise _archive.ArchiveBusy(f"case {case_id}: another process is computing it") from None

    def release(self) -> None:
        os.close(self.fd)  # closing drops the flock


def _file_state(path: Path):
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _mtime_ns(p: Path) -> int:
    try:
        return os.lstat(p).st_mtime_ns
    except OSError:
        return -1


def same_file(a: Path, b: Path) -> bool:
    """Whether names ``a`` and ``b`` are one file (links not followed)."""
    try:
        sa, sb = os.lstat(a), os.lstat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def safe_source(p: Path, out: Path) -> bool:
    """Whether ``p`` may serve as a finished archive: a regular file, not a symlink, that
    resolves inside the artifact root ``out`` (a study folder linked to elsewhere does not)."""
    try:
        st = os.lstat(p)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and safeio.is_inside(p, out)


def link_archive(src: Path, dst: Path, root: Path | None = None) -> str:
    """Make ``dst`` the same finished archive as ``src``
    (:func:`pipeline.store.safeio.link_or_copy`: a hard link, or a copy where links are not
    possible; atomic, a symlink at ``dst`` is replaced, not followed).  An ``.rrd`` view beside
    ``src`` comes along (unless it is a link).
    ``root``: the artifact root; ``src`` must be a regular file (not a symlink) inside it and
    ``dst`` must resolve inside it, else :class:`pipeline.store.safeio.UnsafePath`.  Returns
    ``"link"``, ``"copy"`` or ``"same"`` (``dst`` already is ``src``)."""
    src, dst = Path(src), Path(dst)
    how = "same"
    for s, d in ((src, dst), (src.with_suffix(".rrd"), dst.with_suffix(".rrd"))):
        if not os.path.lexists(s):
            continue
        if not safe_source(s, root if root is not None else s.parent):
            if s == src:
                raise safeio.UnsafePath(
                    f"{s}: not a regular file inside {root}; not used as a cached archive"
                )
            continue  # a linked .rrd view is left out
        if same_file(s, d):
            continue
        h = safeio.link_or_copy(s, d, root)
        if s == src:
            how = h
    return how


def _origin(how: str, src: Path) -> str:
    return f"{'copied' if how == 'copy' else 'linked'} from {src.parent.name}"


class CaseStore:
    """The archived cases under the artifact root ``out``.  ``log``: where the one-line
    notices go (an archive moved aside), ``print`` to stderr by default; ``fingerprint``: the
    code fingerprint of the archives it serves (default: the running code's)."""

    def __init__(self, out: Path, log=print, fingerprint: str | None = None):
        self.out = Path(out)
        self.log = log
        #: the code fingerprint an archive must carry to be served: the running code's
        #: (:func:`pipeline.store.provenance.code_fingerprint`) unless a run computes with
        #: another stage (:func:`pipeline.store.provenance.stage_fingerprint`)
        self.fingerprint = fingerprint or _provenance.code_fingerprint()

    # ------------------------------------------------------------------ looking up

    def places(self, case: Case) -> list[Path]:
        """Where an archive of ``case`` may be: its own study folder's file first, then the
        same file name (same case id) in every other study folder under ``out``, in name
        order (hidden folders are the pipeline's, not studies)."""
        return self.places_named(case.study, case.filename)

    def places_named(self, study: str, filename: str) -> list[Path]:
        """:meth:`places` of the archive ``filename`` of study ``study``."""
        out = [self.out / study / filename]
        try:
            folders = sorted(self.out.iterdir())
        except OSError:
            return out
        for d in folders:
            if d.name.startswith(".") or d.name == study or not d.is_dir():
                continue
            out.append(d / filename)
        return out

    def checked(self, path: Path, reject: bool = False):
        """``(metadata, result)`` of a finished archive that is verified (every byte, its
        content digest, its case id against its file name and its own metadata:
        :func:`pipeline.store.archive.read_verified`) and was computed by the running code
        (same code fingerprint); None otherwise (an archive of older code is stale: the case
        is computed again).  With ``reject``, an archive that fails verification is never
        left to be served: it is moved aside to ``NAME.rejected`` with one line on stderr,
        provided it is still the file that failed (a run that has just renamed a fresh
        archive into place keeps it)."""
        before = _file_state(path)
        try:
            meta, res = _archive.read_verified(path)
        except _archive.ArchiveError as e:
            if reject:
                aside = Path(str(path) + REJECTED_SUFFIX)
                if _file_state(path) != before:
                    moved = "not moved aside: it was replaced while being checked"
                else:
                    try:
                        os.replace(path, aside)
                        moved = f"moved aside to {aside.name}"
                    except OSError as oe:
                        moved = f"could not move it aside ({oe.strerror})"
                self.log(f"rejected {e}; {moved}; it is not served", file=sys.stderr)
            return None
        if meta["provenance"].get("code_fingerprint") != self.fingerprint:
            return None
        return meta, res

    def is_current(self, path: Path) -> bool:
        """Whether ``path`` is a verified archive of the running code; reads only."""
        return self.checked(path) is not None

    def find(
        self, case: Case, reject: bool = True, since_ns: int | None = None
    ) -> tuple[Path, Result | None] | None:
        """``(path, result)`` of a finished, verified archive of ``case`` computed by the
        running code, the first of :meth:`places` that has one; None if there is none.  With
        ``reject``, archives that fail verification on the way are moved aside; with
        ``since_ns``, only an archive written at or after that time (``time.time_ns()``)."""
        for p in self.places(case):
            if safe_source(p, self.out) and (since_ns is None or _mtime_ns(p) >= since_ns):
                got = self.checked(p, reject)
                if got is not None:
                    return p, got[1]
        return None

    def archived(self, case: Case) -> Path:
        """The archive to read for ``case`` (the report's, the API's and ``verify``'s look-up):
        :meth:`archived_named` of its study and file name."""
        return self.archived_named(case.study, case.filename)

    def archived_named(self, study: str, filename: str) -> Path:
        """The archive ``filename`` of study ``study`` to read.

        Its own path if a file is there (complete or damaged: the reader reports what it
        finds).  Else, among the same case id archived under other study folders (after
        ``run fig7``, Figs. 3-6 read fig7's cases), one that verifies: the first made by the
        running code, else the first of any code (reading is not serving a cached result, so
        an older archive is still data).  Else its own path if its ``.partial`` or
        ``.rejected`` is there, else the first corrupt copy elsewhere (the reader names it),
        else its own path (missing).  Corrupt copies are never moved here."""
        places = self.places_named(study, filename)
        own = places[0]
        if os.path.lexists(own):
            return own
        older = corrupt = None
        for p in places[1:]:
            if not safe_source(p, self.out):
                continue
            try:
                meta, _ = _archive.read_verified(p)
            except _archive.ArchiveError:
                corrupt = corrupt or p
                continue
            if meta["provenance"].get("code_fingerprint") == self.fingerprint:
                return p
            older = older or p
        if older is not None:
            return older
        if any(
            os.path.lexists(p)
            for p in (_archive.partial_path(own), Path(str(own) + REJECTED_SUFFIX))
        ):
            return own
        return corrupt or own

    # ------------------------------------------------------------------ serving

    def reuse(self, case: Case, since_ns: int | None = None) -> Found | None:
        """A finished archive of ``case`` in its own folder: there already (``archived``), or
        linked from another study folder (``linked``); None if there is none.  ``since_ns``:
        only one written at or after that time (:meth:`find`)."""
        found = self.find(case, since_ns=since_ns)
        if found is None:
            return None
        src, res = found
        own = case.path(self.out)
        if src == own:
            return Found(own, res)
        how = link_archive(src, own, self.out)
        return Found(own, res, _outcomes.LINKED, _origin(how, src))

    def obtain(self, case: Case, force: bool = False, wait: bool = False) -> Found | Claim | Busy:
        """What a run of ``case`` starts from: its finished archive (:meth:`reuse`; not under
        ``force``), else the :class:`Claim` to compute it, else :class:`Busy` (another process
        holds the claim and ``wait`` is False).

        ``wait``: block on another process's claim; only after an ``obtain`` that found the
        case busy, so what that process archived while we waited is fresh and served even
        under ``force`` (an older archive of the case is not).  The archive is looked for
        again once the claim is held: another run may have finished the case between the
        look and the claim."""
        if not force:
            found = self.reuse(case)
            if found is not None:
                return found
        waited_since = time.time_ns() if force and wait else None
        try:
            claim = Claim(self.out, case.case_id, wait=wait)
        except _archive.ArchiveBusy as e:
            return Busy(str(e))
        if not force or wait:
            try:
                found = self.reuse(case, since_ns=waited_since)
            except BaseException:  # a link that cannot be made: the claim is not kept
                claim.release()
                raise
            if found is not None:
                claim.release()
                return found
        return claim

    def share(self, src: Path, case: Case, force: bool = False) -> tuple[str, str]:
        """Link the finished archive ``src`` (of one case id) into ``case``'s own folder, where
        a sweep has the same id in a second study; ``(obtained, origin)``: ``archived`` if
        it is there already (the same file, or, without ``force``, a current archive),
        else ``linked`` (re-linked after a recompute under ``force``)."""
        dst = case.path(self.out)
        if safe_source(dst, self.out) and (
            os.path.samefile(src, dst) or (not force and self.is_current(dst))
        ):
            return _outcomes.ARCHIVED, ""
        how = link_archive(src, dst, self.out)
        return _outcomes.LINKED, _origin(how, Path(src))
