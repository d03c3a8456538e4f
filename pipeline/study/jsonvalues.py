"""JSON-safe values and canonical JSON, the one encoding of the case id (docs/design.md
section 1) and of the archive's messages (section 3).

A leaf module that never imports numpy itself: the study checks (which must stay numpy-free,
so that ``--help`` and ``list`` start in well under 0.1 s) and ``messages`` share it.  A numpy
value can only reach :func:`plain` when numpy is loaded already, so its branch imports numpy lazily.
"""

from __future__ import annotations

import json
import math
from typing import Any


def enc_float(x) -> float | str:
    """A float as JSON: itself when finite, else the string 'NaN', 'Infinity' or '-Infinity'."""
    x = float(x)
    if math.isfinite(x):
        return x
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def map_nested(x, f):
    if isinstance(x, list):
        return [map_nested(v, f) for v in x]
    return f(x)


def enc_array(a) -> Any:
    """An array (any shape) as nested lists of float64 JSON numbers/strings; None stays None."""
    if a is None:
        return None
    import numpy as np

    arr = np.asarray(a, dtype=np.float64)
    if np.all(np.isfinite(arr)):
        return arr.tolist()
    return map_nested(arr.tolist(), enc_float)


def plain(x):
    """Scenario/option values -> JSON-safe: tuples -> lists, dict keys -> str, numpy arrays ->
    float64 lists, numpy scalars -> Python, non-finite floats -> strings."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if type(x).__module__ == "numpy":
        import numpy as np

        if isinstance(x, np.ndarray):
            return enc_array(x)
        x = x.item()  # a numpy scalar -> the Python bool, int or float
    if isinstance(x, bool):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return enc_float(x)
    return x


def dumps(obj) -> str:
    """Canonical JSON: sorted keys, no spaces, repr floats, no NaN literals (they are strings)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
