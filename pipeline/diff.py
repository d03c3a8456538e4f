"""Regression diff of archives: ``python -m pipeline diff A B [--rtol R] [--atol M]``.

A and B are two archives, or two study folders whose cases are matched by case id.  For each
case a table: energy [J] (both, relative change), data delivered [Mbit], largest trajectory
deviation [m], iterations, status.  Beyond the table every non-timing field of the result and
of every iterate, and the ``case`` and ``scenario`` metadata, are compared; timing fields
(``*_time_s``) and provenance are ignored.  Numbers agree when
``|a - b| <= atol + rtol * |b|`` (NaN equals NaN); strings, booleans, integers and shapes must
be equal.

Exit code: 0 everything agrees, 1 something differs (each difference names the case and the
field), 2 unusable input (missing, ``.partial``, corrupt, or a file against a folder).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .archive import PARTIAL_SUFFIX, Archive, ArchiveError, read_archive

_RESULT_FIELDS = ("technique", "Q_mbit", "energy_j", "q_m", "T_s", "tau_s", "eta_s", "data_mbit",
                  "feasible", "converged", "iterations", "status")
_ITERATE_FIELDS = ("iteration", "q_m", "T_s", "tau_s", "eta_s", "A", "objective_j", "energy_j",
                   "solver_status")


class Unusable(Exception):
    """Input that cannot be compared (exit 2)."""


def _close(a, b, rtol: float, atol: float) -> tuple[bool, str]:
    """(agree, why-not) for two values of one field."""
    if a is None or b is None:
        return (a is None and b is None), f"{'None' if a is None else 'array'} vs {'None' if b is None else 'array'}"
    if isinstance(a, (str, bool, np.bool_)) or isinstance(b, (str, bool, np.bool_)):
        return a == b, f"{a!r} vs {b!r}"
    if isinstance(a, (int, np.integer)) and isinstance(b, (int, np.integer)):
        return int(a) == int(b), f"{a} vs {b}"
    if isinstance(a, (dict, list, tuple)) and not isinstance(a, np.ndarray):
        return a == b, f"{a!r} vs {b!r}"
    A, B = np.asarray(a, float), np.asarray(b, float)
    if A.shape != B.shape:
        return False, f"shape {A.shape} vs {B.shape}"
    ok = np.isclose(A, B, rtol=rtol, atol=atol, equal_nan=True)
    if ok.all():
        return True, ""
    idx = np.unravel_index(np.argmax(~ok), A.shape) if A.ndim else ()
    av, bv = (float(A[idx]), float(B[idx])) if A.ndim else (float(A), float(B))
    where = f" at {tuple(int(i) for i in idx)}" if A.ndim else ""
    rel = abs(av - bv) / abs(bv) if bv else float("inf")
    return False, f"{av!r} vs {bv!r}{where} (rel. change {rel:.3g})"


def _rel(a: float, b: float) -> float:
    if a == b or (np.isnan(a) and np.isnan(b)):
        return 0.0
    return (b - a) / abs(a) if a else float("inf")


def compare(a: Archive, b: Archive, rtol: float, atol: float) -> tuple[list[str], list[tuple]]:
    """Differences (one line each, naming the field) and the table rows of one case pair."""
    diffs: list[str] = []
    for section in ("case", "scenario"):
        da, db = getattr(a, section), getattr(b, section)
        for key in sorted(set(da) | set(db)):
            if section == "case" and key == "study":  # a case may live in several study folders
                continue
            ok, why = _close(da.get(key), db.get(key), rtol, atol)
            if not ok:
                diffs.append(f"{section}.{key}: {why}")
    rows: list[tuple] = []
    ra, rb = a.result, b.result
    if ra is not None and rb is not None:
        for f in _RESULT_FIELDS:
            ok, why = _close(getattr(ra, f), getattr(rb, f), rtol, atol)
            if not ok:
                diffs.append(f"result.{f}: {why}")
        for k in sorted(set(ra.residuals) | set(rb.residuals)):
            ok, why = _close(ra.residuals.get(k), rb.residuals.get(k), rtol, atol)
            if not ok:
                diffs.append(f"result.residuals.{k}: {why}")
        dq = (float(np.max(np.linalg.norm(ra.q_m - rb.q_m, axis=1)))
              if ra.q_m.shape == rb.q_m.shape else float("nan"))
        rows = [
            ("energy_j [J]", f"{ra.energy_j:.10g}", f"{rb.energy_j:.10g}", f"{_rel(ra.energy_j, rb.energy_j):+.3g}"),
            ("data_mbit [Mbit]", _vec(ra.data_mbit), _vec(rb.data_mbit),
             f"{_maxrel(ra.data_mbit, rb.data_mbit):+.3g}"),
            ("max |q_A - q_B| [m]", "", "", "shape differs" if np.isnan(dq) else f"{dq:.3g}"),
            ("iterations", str(ra.iterations), str(rb.iterations), ""),
            ("status", ra.status, rb.status, ""),
        ]
    elif (ra is None) != (rb is None):
        diffs.append("result: present in one archive only")
    if a.iterates is not None and b.iterates is not None:
        if len(a.records) != len(b.records):
            diffs.append(f"iterates: {len(a.records)} vs {len(b.records)} iterations")
        bad = []
        for ia, ib in zip(a.records, b.records):
            for f in _ITERATE_FIELDS:
                ok, why = _close(getattr(ia, f), getattr(ib, f), rtol, atol)
                if not ok:
                    bad.append(f"iterate[{ia.iteration}].{f}: {why}")
                    break
        if bad:
            more = f" (and {len(bad) - 1} later iterates differ)" if len(bad) > 1 else ""
            diffs.append(bad[0] + more)
    if a.rate_curve is not None or b.rate_curve is not None:
        if a.rate_curve is None or b.rate_curve is None:
            diffs.append("rate_curve: present in one archive only")
        else:
            for col in sorted(set(a.rate_curve.columns) | set(b.rate_curve.columns)):
                if col.endswith("_time_s"):
                    continue
                va = a.rate_curve[col].to_numpy() if col in a.rate_curve else None
                vb = b.rate_curve[col].to_numpy() if col in b.rate_curve else None
                ok, why = _close(va, vb, rtol, atol)
                if not ok:
                    diffs.append(f"rate_curve.{col}: {why}")
    return diffs, rows


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.atleast_1d(v)) + "]"


def _maxrel(a, b) -> float:
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    if a.shape != b.shape:
        return float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(a == b, 0.0, (b - a) / np.abs(a))
    return float(r[np.argmax(np.abs(r))]) if r.size else 0.0


def _load(p: Path) -> Archive:
    try:
        return read_archive(p)
    except ArchiveError as e:
        raise Unusable(str(e)) from None


def _folder(d: Path) -> dict[str, Path]:
    partial = sorted(d.glob("*" + PARTIAL_SUFFIX))
    partial = [p for p in partial if p.name.endswith(".mcap" + PARTIAL_SUFFIX)]
    if partial:
        raise Unusable(f"{partial[0]}: incomplete archive (.partial) in {d}; finish or remove the run")
    out: dict[str, Path] = {}
    for p in sorted(d.glob("*.mcap")):
        cid = p.stem.rsplit("_", 1)[-1]
        if cid in out:
            raise Unusable(f"{p}: case id {cid} appears twice in {d}")
        out[cid] = p
    if not out:
        raise Unusable(f"{d}: no archives (*.mcap) in this folder")
    return out


def _pairs(a: Path, b: Path) -> tuple[list[tuple[str, Path, Path]], list[str]]:
    for p in (a, b):
        if not p.exists():
            raise Unusable(f"{p}: no such archive or study folder")
    if a.is_dir() != b.is_dir():
        raise Unusable(f"{a} and {b}: compare two archives or two study folders, not one of each")
    if not a.is_dir():
        return [("", a, b)], []
    fa, fb = _folder(a), _folder(b)
    only = [f"case {c}: only in {a} ({fa[c].name})" for c in sorted(set(fa) - set(fb))]
    only += [f"case {c}: only in {b} ({fb[c].name})" for c in sorted(set(fb) - set(fa))]
    return [(c, fa[c], fb[c]) for c in sorted(set(fa) & set(fb))], only


def main(a: Path, b: Path, rtol: float = 1e-9, atol: float = 0.0, out=None) -> int:
    """Compare A and B; print a table per case and every difference.  Returns 0, 1 or 2."""
    out = out or sys.stdout
    a, b = Path(a), Path(b)
    try:
        pairs, only = _pairs(a, b)
        loaded = [(c, _load(pa), _load(pb)) for c, pa, pb in pairs]
    except Unusable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    n_diff = len(only)
    for line in only:
        print(f"DIFF {line}", file=out)
    for _c, A, B in loaded:
        cid = A.case_id
        label = f"case {cid} ({A.case.get('technique')}, Q = {_vec(A.case.get('Q_mbit') or [])} Mbit)"
        if A.case_id != B.case_id:
            label = f"case {A.case_id} vs {B.case_id} ({A.case.get('technique')})"
        diffs, rows = compare(A, B, rtol, atol)
        print(f"{label}: {'differs' if diffs else 'agrees'} (rtol = {rtol:g}, atol = {atol:g})", file=out)
        if rows:
            print(f"  {'field':<22} {'A':>24} {'B':>24} {'change':>12}", file=out)
            for r in rows:
                print(f"  {r[0]:<22} {r[1]:>24} {r[2]:>24} {r[3]:>12}", file=out)
        for d in diffs:
            print(f"DIFF case {cid}: {d}", file=out)
        n_diff += bool(diffs)
    total = len(loaded) + len(only)
    print(f"{total - n_diff} of {total} cases agree", file=out)
    return 1 if n_diff else 0
