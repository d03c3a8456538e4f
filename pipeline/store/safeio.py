"""Safe file creation under the artifact root ``--out``: exclusive temporaries, atomic renames,
no links followed, nothing written outside the root.  Standard library only; used by every
module that writes a file (archive writer, live view, sweep, runner, report).

The rules:

* A file is written to a temporary that this process creates exclusively
  (``O_CREAT | O_EXCL | O_NOFOLLOW``: a symlink or any other file already at that name is
  never opened), then renamed over the final name.  ``rename`` replaces a symlink at the
  final name instead of following it, so the final name is always absent, old or complete.
* On any error the temporary is removed and the :class:`OSError` propagates (the command
  line turns it into one line and exit 1: disk full, read-only directory).
* A directory written into must resolve (``realpath``) inside the resolved root: a study
  folder that is a symlink to elsewhere is refused (:class:`UnsafePath`), a symlink loop or a
  regular file where a directory belongs is an :class:`OSError` naming it.
* A fixed working name that the pipeline owns (``NAME.mcap.partial``, ``NAME.rrd.partial``,
  a claim lock) is cleared with :func:`clear_name` when it holds a symlink: the link is
  removed, never followed (:func:`open_locked` opens and locks the archive's and the claim's).

The checks read the file tree and then write, so a process that swaps a directory for a link
in between can still win the race; they protect against links left in ``--out`` (by a user,
another tool or an earlier run), not against a concurrent attacker with write access to it.
"""

from __future__ import annotations

import errno
import os
import secrets
import stat
from contextlib import contextmanager
from pathlib import Path

O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
#: flags of an exclusively created file: fails on any existing name, link or not
EXCLUSIVE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | O_NOFOLLOW | O_CLOEXEC
FILE_MODE = 0o644


class UnsafePath(OSError):
    """A write that would leave the artifact root or go through a link; refused.  The message
    is one line naming the path."""


def describe(e: OSError) -> str:
    """One line for an :class:`OSError`: ``PATH: strerror`` (or its message)."""
    if e.strerror and e.filename is not None:
        return f"{os.fsdecode(e.filename)}: {e.strerror}"
    return " ".join(str(e).split())


def named(e: OSError, path: Path) -> OSError:
    """``e`` if it names a file, else the same error naming ``path`` (for one-line messages)."""
    if e.filename is not None or e.errno is None:
        return e
    return type(e)(e.errno, e.strerror or os.strerror(e.errno), str(path))


def _real(p: Path) -> str:
    return os.path.realpath(os.path.abspath(p))


def is_inside(path: Path, root: Path) -> bool:
    """Whether ``path`` resolves (following every link) to ``root`` (resolved) or below it."""
    r, p = _real(root), _real(path)
    return p == r or p.startswith(r.rstrip(os.sep) + os.sep)


def _check_dir(d: Path) -> None:
    """``d`` exists and is a directory (following links); else an OSError naming it."""
    st = os.stat(d)  # a symlink loop raises ELOOP naming d
    if not stat.S_ISDIR(st.st_mode):
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(d))


def ensure_dir(d: Path, root: Path | None = None) -> Path:
    """Create directory ``d`` (and its parents) if needed and return it.

    With ``root``: ``d`` must lie under ``root`` (created too if needed), and every component
    from ``root`` down to ``d`` must resolve inside the resolved ``root`` (a symlinked folder
    pointing elsewhere raises :class:`UnsafePath`).  A regular file or a symlink loop where a
    directory belongs raises an :class:`OSError` naming that component."""
    d = Path(d)
    if root is None:
        _mkdirs(d)
        return d
    root = Path(root)
    _mkdirs(root)
    try:
        rel = d.relative_to(root)
    except ValueError:
        try:
            rel = Path(os.path.abspath(d)).relative_to(os.path.abspath(root))
        except ValueError:
            raise UnsafePath(f"{d}: outside the artifact root {root}; refused") from None
    if ".." in rel.parts:
        raise UnsafePath(f"{d}: '..' in a path under the artifact root {root}; refused")
    p = root
    for part in rel.parts:
        p = p / part
        try:
            os.mkdir(p)
        except FileExistsError:
            pass
        check_folder(p, root)
    return d


def check_folder(d: Path, root: Path) -> None:
    """If anything exists at ``d``: it is a directory (links followed) that resolves inside
    ``root``; else an :class:`OSError` (symlink loop, not a directory) or :class:`UnsafePath`
    naming ``d``.  Writes nothing."""
    if not os.path.lexists(d):
        return
    _check_dir(d)
    if not is_inside(d, root):
        raise UnsafePath(
            f"{d}: links to {_real(d)}, outside the artifact root {_real(root)}; refused"
        )


def _mkdirs(d: Path) -> None:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        pass  # a file or a link loop: _check_dir names it
    except NotADirectoryError:
        for a in [d, *d.parents]:  # name the component that is not a directory
            if os.path.lexists(a):
                _check_dir(a)
        raise
    _check_dir(d)


def check_target(path: Path, root: Path | None = None) -> Path:
    """A file may be written at ``path``: its folder is a directory (inside ``root`` if
    given) and ``path`` is not a directory.  Creates the folder; returns ``path``."""
    path = Path(path)
    ensure_dir(path.parent, root)
    if os.path.isdir(path) and not os.path.islink(path):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return path
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):  # a device, FIFO or socket: never
        raise FileExistsError(
            errno.EEXIST, "exists and is not a regular file; not replaced", str(path)
        )
    return path


def temp_name(path: Path) -> Path:
    """A fresh hidden name beside ``path`` for its temporary (``.NAME.<pid><random>.partial``)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}{secrets.token_hex(4)}.partial")


def create_exclusive(path: Path, mode: int = FILE_MODE) -> int:
    """Create ``path`` for writing, failing if anything (a file, a link, a dangling link)
    exists at that name; returns the file descriptor."""
    return os.open(path, EXCLUSIVE, mode)


def clear_name(path: Path) -> None:
    """Remove a symlink or a stale regular file at ``path`` (never following a link) so that
    :func:`create_exclusive` can create it; a directory there is an OSError naming it."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def open_locked(path: Path, wait: bool = False, private: bool = False) -> int:
    """Open (create if needed) ``path`` read-write and take an exclusive ``flock`` on it;
    returns the file descriptor.  The kernel drops the lock when the holder dies (even by
    SIGKILL), so the lock of a killed process never blocks.  ``wait``: block until the lock is
    free; else :class:`BlockingIOError` if another process holds it.

    Links are never followed: a symlink at the name is removed and a fresh file created
    exclusively.  Another existing file that is not a regular file raises
    :class:`UnsafePath`, unless ``private`` (the caller will write into the file, so it must
    be this name's alone): then it is replaced, and so is a regular file with another hard
    link.  A name replaced between the open and the lock is opened again, so the lock is held
    on the file that is at ``path``."""
    import fcntl

    path = Path(path)
    while True:
        try:
            fd = os.open(
                path, os.O_RDWR | os.O_CREAT | os.O_EXCL | O_NOFOLLOW | O_CLOEXEC, FILE_MODE
            )
        except FileExistsError:
            try:
                fd = os.open(path, os.O_RDWR | O_NOFOLLOW | O_CLOEXEC)
            except FileNotFoundError:
                continue  # removed meanwhile: create it
            except OSError:
                if not os.path.islink(path):
                    raise
                clear_name(path)  # a symlink: removed, never followed
                continue
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or (private and st.st_nlink != 1):
                os.close(fd)
                if not private:
                    raise UnsafePath(f"{path}: not a regular file; cannot take its lock") from None
                clear_name(path)  # not ours to write into (another name of some file)
                continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BaseException:
            os.close(fd)
            raise
        try:
            here = os.lstat(path)
        except FileNotFoundError:
            here = None
        if here is None or here.st_ino != os.fstat(fd).st_ino:
            os.close(fd)  # replaced between open and lock: lock what is there now
            continue
        return fd


def link_or_copy(src: Path, dst: Path, root: Path | None = None) -> str:
    """Make ``dst`` the same file as ``src``: a hard link, or a copy (data, mode and times;
    fsynced) where links are not possible (another file system).  Atomic (an exclusively
    created temporary, then rename), so ``dst`` is always absent, old or complete, and a
    symlink at ``dst`` is replaced, not followed; ``src`` is never read through a link.
    ``root`` as in :func:`check_target`.  Returns ``"link"`` or ``"copy"``."""
    import shutil

    dst = check_target(dst, root)
    tmp = temp_name(dst)
    try:
        os.link(src, tmp)  # link(2) never follows or overwrites anything at tmp
    except OSError:
        with (
            open(os.open(src, os.O_RDONLY | O_NOFOLLOW | O_CLOEXEC), "rb") as fi,
            atomic_file(dst, root) as fo,
        ):
            shutil.copyfileobj(fi, fo, 1 << 20)
            fo.flush()  # before the times are set: no write may follow
            st = os.fstat(fi.fileno())
            os.fchmod(fo.fileno(), stat.S_IMODE(st.st_mode))
            os.utime(fo.fileno(), ns=(st.st_atime_ns, st.st_mtime_ns))
        return "copy"
    try:
        os.replace(tmp, dst)
    except OSError as e:
        _unlink_quietly(tmp)
        raise named(e, dst) from None
    return "link"


def fsync_dir(d: Path) -> None:
    """Make a rename in ``d`` durable (best effort: some file systems cannot fsync a folder)."""
    try:
        fd = os.open(str(d), os.O_RDONLY | O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _unlink_quietly(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


@contextmanager
def atomic_file(path: Path, root: Path | None = None, durable: bool = True):
    """``with atomic_file(p) as fh: fh.write(b"...")``: a binary file object on an exclusively
    created temporary beside ``p``, renamed to ``p`` when the block ends without error (after
    an fsync if ``durable``); on any error the temporary is removed and the error raised."""
    path = check_target(path, root)
    tmp = temp_name(path)
    fh = os.fdopen(create_exclusive(tmp), "wb")
    try:
        try:
            yield fh
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        finally:
            fh.close()
        os.replace(tmp, path)
    except OSError as e:
        _unlink_quietly(tmp)
        raise named(e, path) from None
    except BaseException:
        _unlink_quietly(tmp)
        raise
    if durable:
        fsync_dir(path.parent)


def atomic_write_bytes(path: Path, data: bytes, root: Path | None = None) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path, root) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(
    path: Path, text: str, root: Path | None = None, encoding: str = "utf-8"
) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_file`)."""
    return atomic_write_bytes(path, text.encode(encoding), root)


def save_figure_atomic(fig, path: Path, root: Path | None = None, **savefig_kw) -> Path:
    """``fig.savefig`` to ``path`` atomically; the format is the suffix of ``path``."""
    path = Path(path)
    with atomic_file(path, root) as fh:
        fig.savefig(fh, format=path.suffix.lstrip("."), **savefig_kw)
    return path
