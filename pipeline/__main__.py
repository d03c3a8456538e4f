"""``python -m pipeline``: see :mod:`pipeline.cli`."""

import os
import sys


def _standard_streams() -> None:
    """Started with a standard stream closed (``>&-``, ``2>&-``): put /dev/null there, so that
    output goes nowhere instead of raising, and no file we open later gets fd 0, 1 or 2 (a
    stray print would then write into an archive)."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            new = os.open(os.devnull, os.O_RDWR)
            if new != fd:
                os.dup2(new, fd)
                os.close(new)
    if sys.stdout is None:
        sys.stdout = open(1, "w", closefd=False)
    if sys.stderr is None:
        sys.stderr = open(2, "w", closefd=False)


_standard_streams()

from pipeline.cli import main  # noqa: E402  (after the streams exist)

sys.exit(main())
