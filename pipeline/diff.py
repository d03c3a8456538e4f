"""Regression diff of archives: ``python -m pipeline diff A B [--profile P | --rtol R --atol M]``.

A and B are two archives, two study folders, or two artifact roots (``--out`` folders: every
study folder in them), whose cases are matched by case id.  For each
case a table: energy [J] (both, relative change), data delivered [Mbit], largest trajectory
deviation [m], largest T / tau deviations [s], iterations, status; then one ``DIFF`` line per
field that differs beyond the tolerance profile.  Timing fields (``*_time_s``) and provenance
are never compared.  The ``case`` and ``scenario`` metadata (the inputs) must be equal.

Tolerance profiles (the profile and its figures are printed in the output):

* ``exact``: bit identity of every field of the result and of every iterate.  Holds for two
  runs on one machine with one set of package versions.
* ``physical`` (the default): what an interior-point solution determines, judged on the
  original problem.  An SCA run is determined only to the solver's tolerance, so two machines
  (other SIMD code paths in numpy and Clarabel, same package versions) agree in the physics, not
  in the last bits; see :data:`PHYSICAL` for each figure and the measurements behind it.
* ``custom``: ``--rtol R --atol M``: ``|a - b| <= M + R |b|`` for every number of the result
  and of every iterate (the pre-profile behaviour).

Exit code: 0 everything agrees, 1 something differs (each difference names the case and the
field), 2 unusable input (missing, ``.partial``, corrupt, not the case its name says, or
two different kinds of input).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.store.archive import PARTIAL_SUFFIX, Archive, ArchiveError, read_archive
from pipeline.study.cases import determining_solver, id_from_filename, id_from_metadata
from pipeline.study.outcomes import SOLVED_STATUSES, TEXT, judge_result


@dataclass(frozen=True)
class Profile:
    """How close two archives of one case must be.  Absolute tolerances in the field's unit
    ([J], [Mbit], [m], [s]); ``None`` means the field is compared with ``rtol``/``atol``."""

    name: str
    rtol: float = 0.0  # default for every number not named below [-]
    atol: float = 0.0  # default absolute tolerance [field's unit]
    energy_rtol: float | None = None  # E_tot [-]
    data_atol: float | None = None  # data delivered per UE [Mbit]
    q_atol: float | None = None  # trajectory, per coordinate [m]
    time_atol: float | None = None  # T, tau, eta per segment [s]
    rate_rtol: float | None = None  # Fig. 2 curve [-]
    iterations_within: int = 0  # |iterations A - iterations B| allowed [-]
    residuals_by_sign: bool = False  # compare residuals only as satisfied (<= 0) or violated
    every_iterate: bool = True  # compare every iterate (else iteration 0 and the common last)
    # Clarabel's Solved and AlmostSolved count as one status: both are accepted by the SCA
    # (pipeline.study.outcomes.SOLVED_STATUSES), and which one the last subproblem reaches depends
    # on its last-digit accuracy (AlmostSolved = met the reduced tolerances only)
    solved_alike: bool = False

    def tol(self, field: str) -> tuple[float, float]:
        """(rtol, atol) of one field of a result or iterate."""
        if field in ("energy_j", "objective_j") and self.energy_rtol is not None:
            return self.energy_rtol, 0.0
        if field == "data_mbit" and self.data_atol is not None:
            return 0.0, self.data_atol
        if field == "q_m" and self.q_atol is not None:
            return 0.0, self.q_atol
        if field in ("T_s", "tau_s", "eta_s") and self.time_atol is not None:
            return 0.0, self.time_atol
        if field == "rate" and self.rate_rtol is not None:
            return self.rate_rtol, 0.0
        return self.rtol, self.atol

    def describe(self) -> str:
        if self.name != "physical":
            return f"profile {self.name}: rtol = {self.rtol:g}, atol = {self.atol:g}"
        return (
            f"profile physical: energy rtol {self.energy_rtol:g} (+ epsilon per iteration of "
            f"difference), data atol {self.data_atol:g} Mbit, q atol {self.q_atol:g} m, "
            f"T/tau/eta atol {self.time_atol:g} s, iterations within +-{self.iterations_within}, "
            f"feasibility, status and outcome equal, residuals by sign, rate curve rtol "
            f"{self.rate_rtol:g}"
        )


EXACT = Profile("exact")

#: The default profile.  Every figure comes from measuring two "machines" with the pinned
#: package versions (tests/reference/constraints.txt):
#:
#: * M1: the reduced reference study (tests/reference/study.toml, 8 cases) rerun on an
#:   AVX-512 machine against the committed archives made on another x86-64 machine;
#: * M2: the paper's default scenario (N = 328), general / no IRS / matching at Q = 100 and
#:   300 Mbit, run twice on one machine, once with numpy's SIMD dispatch disabled
#:   (NPY_DISABLE_CPU_FEATURES="AVX512_SPR AVX512_ICL X86_V4 X86_V3"), which reproduces M1's
#:   reference archives to 1e-8 (the other machine lacked AVX-512).
#:
#: Largest differences measured, cases with equal iteration counts (M1 | M2):
#:   energy 1.5e-8 | 3.5e-7 relative (matching Q = 100, Clarabel AlmostSolved)
#:     -> energy_rtol 1e-5: 28x the worst, 100x below the SCA's own stopping threshold
#:        epsilon = 1e-4, and every model or algorithm change we made moved E by >= 1e-3;
#:   data delivered 5.9e-4 | 5.1e-5 Mbit (M1: Q = 2, on a UE whose constraint is slack, where
#:     tau sits in a flat direction of E_tot and only the sign of the residual is physical)
#:     -> data_atol 2e-3 Mbit (3.4x; 2 kbit of a >= 2 Mbit constraint);
#:   trajectory 2.5e-4 | 7.3e-4 m (largest |q_A[n] - q_B[n]|) -> q_atol 1e-2 m (14x);
#:   T, tau, eta 6.1e-6 | 2.2e-5 s per segment -> time_atol 2e-4 s (9x);
#:   iteration counts: equal in 13 of 14 cases; general Q = 100 stopped after 13 iterations on
#:   one and 14 on the other, because the relative decrease of E_tot at iteration 13 was
#:   1.0002e-4 against epsilon = 1e-4.  One more iteration lowers E_tot by less than
#:   epsilon (measured 9.7e-5, 0.16 J) and moves the trajectory by up to 0.10 m, so when the
#:   counts differ by d (<= iterations_within = 2) the energy tolerance grows by d * epsilon,
#:   and q, T, tau, eta are compared at the last iteration both runs have (measured there:
#:   1.6e-4 m, 1.3e-6 s, 6.9e-8 relative in E) instead of at their different ends;
#:   residuals: every constraint kept its sign (feasible stays feasible) in all 14 cases;
#:   rate curve (Fig. 2): closed form and Monte Carlo are numpy only -> rate_rtol 1e-6.
PHYSICAL = Profile(
    "physical",
    rtol=1e-6,
    atol=0.0,
    energy_rtol=1e-5,
    data_atol=2e-3,
    q_atol=1e-2,
    time_atol=2e-4,
    rate_rtol=1e-6,
    iterations_within=2,
    residuals_by_sign=True,
    every_iterate=False,
    solved_alike=True,
)

PROFILES = {"exact": EXACT, "physical": PHYSICAL}


def custom(rtol: float, atol: float) -> Profile:
    """One uniform tolerance for every number (``--rtol/--atol``)."""
    return Profile("custom", rtol=float(rtol), atol=float(atol))


_RESULT_NUMBERS = ("Q_mbit", "energy_j", "q_m", "T_s", "tau_s", "eta_s", "data_mbit")
_RESULT_EXACT = ("technique", "feasible", "converged")
_ITERATE_FIELDS = ("q_m", "T_s", "tau_s", "eta_s", "A", "objective_j", "energy_j", "g")


class Unusable(Exception):
    """Input that cannot be compared (exit 2)."""


def _close(a, b, rtol: float, atol: float) -> tuple[bool, str]:
    """(agree, why-not) for two values of one field."""
    if a is None or b is None:
        return (
            a is None and b is None
        ), f"{'None' if a is None else 'array'} vs {'None' if b is None else 'array'}"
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
    dev = f"abs. change {abs(av - bv):.3g}" + (f", rel. {abs(av - bv) / abs(bv):.3g}" if bv else "")
    return False, f"{av!r} vs {bv!r}{where} ({dev}; tolerance rtol {rtol:g}, atol {atol:g})"


def _rel(a: float, b: float) -> float:
    if a == b or (np.isnan(a) and np.isnan(b)):
        return 0.0
    return (b - a) / abs(a) if a else float("inf")


def _status(s: str, p: Profile) -> str:
    return "Solved or AlmostSolved" if p.solved_alike and s in SOLVED_STATUSES else s


def _max_abs(x, y) -> str:
    if x is None or y is None:
        return "-" if x is None and y is None else "one is None"
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.shape != y.shape:
        return "shape differs"
    return f"{float(np.max(np.abs(x - y), initial=0.0)):.3g}"


def _compare_iterates(ia, ib, label: str, p: Profile, diffs: list[str]) -> None:
    """One DIFF line at most: the first field of iterate ``ia`` vs ``ib`` beyond tolerance.
    The rate slack ``A`` [sqrt(Mbit)] is a variable of the convex subproblem, not of the
    original problem: only bit-level profiles (exact, custom) compare it."""
    for f in _ITERATE_FIELDS:
        if f == "A" and not p.every_iterate:
            continue
        ok, why = _close(getattr(ia, f), getattr(ib, f), *p.tol(f))
        if not ok:
            diffs.append(f"{label}.{f}: {why}")
            return


def compare(a: Archive, b: Archive, p: Profile = PHYSICAL) -> tuple[list[str], list[tuple]]:
    """Differences (one line each, naming the field) and the table rows of one case pair,
    under tolerance profile ``p``."""
    diffs: list[str] = []
    for section in ("case", "scenario"):  # the inputs: equal in every profile
        da, db = getattr(a, section), getattr(b, section)
        for key in sorted(set(da) | set(db)):
            if section == "case" and key in ("study", "case_id", "reliability_step"):
                continue  # a case may live in several study folders, and be named by an
                # older identity (the pairing is by the current one); a search's step
                # number is a label (a revisited step of Algorithm 2 is one case)
            va, vb = da.get(key), db.get(key)
            if (
                section == "case"
                and key == "solver"
                and isinstance(va, dict)
                and isinstance(vb, dict)
            ):
                va, vb = determining_solver(va), determining_solver(vb)  # cases.identity
            ok, why = _close(va, vb, 0.0, 0.0)
            if not ok:
                diffs.append(f"{section}.{key}: {why}")
    rows: list[tuple] = []
    ra, rb = a.result, b.result
    d_it = 0
    if ra is not None and rb is not None:
        d_it = abs(int(ra.iterations) - int(rb.iterations))
        if d_it > p.iterations_within:
            diffs.append(
                f"result.iterations: {ra.iterations} vs {rb.iterations} (allowed: within "
                f"+-{p.iterations_within})"
            )
        for f in _RESULT_EXACT:
            ok, why = _close(getattr(ra, f), getattr(rb, f), 0.0, 0.0)
            if not ok:
                diffs.append(f"result.{f}: {why}")
        if _status(ra.status, p) != _status(rb.status, p):
            diffs.append(f"result.status: {ra.status!r} vs {rb.status!r}")
        oa, ob = judge_result(ra), judge_result(rb)
        if oa.outcome != ob.outcome:  # converged, not converged, solver stopped, infeasible
            diffs.append(f"outcome: {TEXT[oa.outcome]} vs {TEXT[ob.outcome]}")
        # a different iteration count ends on another SCA iterate: compare E_tot with the
        # stopping threshold added per iteration of difference, and the trajectory and times
        # at the last iterate both runs have (below); data delivered is compared as always
        # (measured with one iteration of difference: 1.5e-4 Mbit)
        eps = float((a.case.get("solver") or {}).get("epsilon", 0.0))
        same_end = d_it == 0 or p.every_iterate
        for f in _RESULT_NUMBERS:
            if not same_end and f in ("q_m", "T_s", "tau_s", "eta_s"):
                continue
            rtol, atol = p.tol(f)
            if f == "energy_j" and d_it and not p.every_iterate:
                rtol += d_it * eps
            ok, why = _close(getattr(ra, f), getattr(rb, f), rtol, atol)
            if not ok:
                diffs.append(f"result.{f}: {why}")
        for k in sorted(set(ra.residuals) | set(rb.residuals)):
            va, vb = ra.residuals.get(k), rb.residuals.get(k)
            if p.residuals_by_sign:
                sa = None if va is None else ("satisfied" if va <= 0 else "violated")
                sb = None if vb is None else ("satisfied" if vb <= 0 else "violated")
                if sa != sb:
                    diffs.append(f"result.residuals.{k}: {sa} ({va!r}) vs {sb} ({vb!r})")
                continue
            ok, why = _close(va, vb, p.rtol, p.atol)
            if not ok:
                diffs.append(f"result.residuals.{k}: {why}")
        dq = (
            float(np.max(np.linalg.norm(ra.q_m - rb.q_m, axis=1)))
            if ra.q_m.shape == rb.q_m.shape
            else float("nan")
        )
        rows = [
            (
                "energy_j [J]",
                f"{ra.energy_j:.10g}",
                f"{rb.energy_j:.10g}",
                f"{_rel(ra.energy_j, rb.energy_j):+.3g}",
            ),
            (
                "data_mbit [Mbit]",
                _vec(ra.data_mbit),
                _vec(rb.data_mbit),
                f"{_maxrel(ra.data_mbit, rb.data_mbit):+.3g}",
            ),
            ("max |q_A - q_B| [m]", "", "", "shape differs" if np.isnan(dq) else f"{dq:.3g}"),
            ("max |T_A - T_B| [s]", "", "", _max_abs(ra.T_s, rb.T_s)),
            ("max |tau_A - tau_B| [s]", "", "", _max_abs(ra.tau_s, rb.tau_s)),
            (
                "iterations",
                str(ra.iterations),
                str(rb.iterations),
                f"{rb.iterations - ra.iterations:+d}",
            ),
            ("status", ra.status, rb.status, ""),
            ("outcome", TEXT[oa.outcome], TEXT[ob.outcome], ""),
        ]
    elif (ra is None) != (rb is None):
        diffs.append("result: present in one archive only")
    if a.iterates is not None and b.iterates is not None:
        if p.every_iterate:
            if len(a.records) != len(b.records):
                diffs.append(f"iterates: {len(a.records)} vs {len(b.records)} iterations")
            bad: list[str] = []
            for ia, ib in zip(a.records, b.records, strict=False):
                _compare_iterates(ia, ib, f"iterate[{ia.iteration}]", p, bad)
            if bad:
                more = f" (and {len(bad) - 1} later iterates differ)" if len(bad) > 1 else ""
                diffs.append(bad[0] + more)
        elif a.records and b.records:
            # iteration 0 (the initial point: no solver involved) and the last iteration both
            # runs have (their ends, when the counts are equal) in the same phase: a coarse
            # phase (solvers/coarse.py) one iteration longer in one run puts a coarse iterate
            # of N / 4 segments where the other has one at N, so the last number both have
            # whose iterates agree in coarsening, refinement and N is compared
            common = min(a.records[-1].iteration, b.records[-1].iteration)
            by_a = {r.iteration: r for r in a.records}
            by_b = {r.iteration: r for r in b.records}

            def phase(r):
                return (r.coarsening, r.refinement, r.N)

            alike = [
                i for i in by_a if i <= common and i in by_b and phase(by_a[i]) == phase(by_b[i])
            ]
            for i in sorted({0, max(alike, default=0)}):
                if i in by_a and i in by_b:
                    _compare_iterates(by_a[i], by_b[i], f"iterate[{i}]", p, diffs)
    if a.rate_curve is not None or b.rate_curve is not None:
        if a.rate_curve is None or b.rate_curve is None:
            diffs.append("rate_curve: present in one archive only")
        else:
            for col in sorted(set(a.rate_curve.columns) | set(b.rate_curve.columns)):
                if col.endswith("_time_s"):
                    continue
                va = a.rate_curve[col].to_numpy() if col in a.rate_curve else None
                vb = b.rate_curve[col].to_numpy() if col in b.rate_curve else None
                ok, why = _close(va, vb, *p.tol("rate"))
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
    if p in _READ:
        return _READ[p]
    try:
        return read_archive(p)
    except ArchiveError as e:
        raise Unusable(str(e)) from None


#: archives read while pairing, by path (each file is read and verified once per diff)
_READ: dict[Path, Archive] = {}


def _current_id(p: Path) -> str:
    """The case id of the archive at ``p`` by today's identity (an archive written while ids
    held the package version is named by its old id; pairing by this matches it with the
    same case of a later run)."""
    arch = _READ.get(p) or _load(p)
    _READ[p] = arch
    try:
        return id_from_metadata(arch.case, arch.scenario, arch.provenance)
    except (KeyError, TypeError, ValueError):
        return arch.case_id


def _folder(d: Path) -> dict[str, Path]:
    partial = sorted(d.glob("*" + PARTIAL_SUFFIX))
    partial = [p for p in partial if p.name.endswith(".mcap" + PARTIAL_SUFFIX)]
    if partial:
        raise Unusable(
            f"{partial[0]}: incomplete archive (.partial) in {d}; finish or remove the run"
        )
    out: dict[str, Path] = {}
    for p in sorted(d.glob("*.mcap")):
        cid = _current_id(p)
        if cid in out:
            # one case under its old and its current name: the current one counts
            if id_from_filename(out[cid]) == cid:
                continue
            if id_from_filename(p) != cid:
                raise Unusable(f"{p}: case id {cid} appears twice in {d}")
        out[cid] = p
    if not out:
        raise Unusable(f"{d}: no archives (*.mcap) in this folder")
    return out


def _has_archives(d: Path) -> bool:
    return any(d.glob("*.mcap")) or any(d.glob("*.mcap" + PARTIAL_SUFFIX))


def _root(d: Path) -> dict[str, Path]:
    """The archives of every study folder of the artifact root ``d`` by case id (a case that
    several studies share, hard-linked, once: from the first folder by name)."""
    out: dict[str, Path] = {}
    for sub in sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if _has_archives(sub):
            for cid, p in _folder(sub).items():
                out.setdefault(cid, p)
    if not out:
        raise Unusable(f"{d}: no archives (*.mcap) in this folder or its study folders")
    return out


def _kind(p: Path) -> str:
    if not p.is_dir():
        return "archive"
    if _has_archives(p):
        return "study folder"
    if any(
        _has_archives(sub) for sub in p.iterdir() if sub.is_dir() and not sub.name.startswith(".")
    ):
        return "artifact root"
    raise Unusable(f"{p}: no archives (*.mcap) in this folder or its study folders")


def _pairs(a: Path, b: Path) -> tuple[list[tuple[str, Path, Path]], list[tuple[Path, Path]]]:
    """The archives matched by case id, and the unmatched ones as (archive, folder it is the
    only one in)."""
    for p in (a, b):
        if not p.exists():
            raise Unusable(f"{p}: no such archive, study folder or artifact root")
    ka, kb = _kind(a), _kind(b)
    if ka != kb:
        raise Unusable(
            f"{a} ({ka}) and {b} ({kb}): compare two archives, two study folders "
            f"or two artifact roots, not one of each"
        )
    if ka == "archive":
        return [("", a, b)], []
    read = _folder if ka == "study folder" else _root
    fa, fb = read(a), read(b)
    only = [(fa[c], fa[c].parent) for c in sorted(set(fa) - set(fb))]
    only += [(fb[c], fb[c].parent) for c in sorted(set(fb) - set(fa))]
    return [(c, fa[c], fb[c]) for c in sorted(set(fa) & set(fb))], only


def main(
    a: Path,
    b: Path,
    rtol: float | None = None,
    atol: float | None = None,
    out=None,
    profile: str | Profile = "physical",
) -> int:
    """Compare A and B; print the profile, a table per case and every difference.  ``rtol``
    or ``atol`` given: the ``custom`` profile with those values (the other one 0); else the
    named ``profile``.  Returns 0, 1 or 2."""
    out = out or sys.stdout
    a, b = Path(a), Path(b)
    _READ.clear()  # files may have changed since another diff in this process
    if rtol is not None or atol is not None:
        prof = custom(rtol or 0.0, atol or 0.0)
    else:
        prof = profile if isinstance(profile, Profile) else PROFILES[profile]
    try:
        pairs, only = _pairs(a, b)
        loaded = [(c, _load(pa), _load(pb)) for c, pa, pb in pairs]
        for _c, A, B in loaded:
            ka, kb = A.case.get("kind", "sca"), B.case.get("kind", "sca")
            if ka != kb:  # a plan and a verification (or a rate curve) are not one case
                raise Unusable(
                    f"{A.path} (kind {ka}) and {B.path} (kind {kb}): compare "
                    f"two archives of one kind"
                )
        alone = [(_load(p), d) for p, d in only]  # a case in one folder only must be sound too
    except Unusable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(prof.describe(), file=out)
    n_diff = len(alone)
    for arch, folder in alone:
        print(f"DIFF case {arch.case_id}: only in {folder} ({arch.path.name})", file=out)
    for _c, A, B in loaded:
        cid = A.case_id
        label = (
            f"case {cid} ({A.case.get('technique')}, Q = {_vec(A.case.get('Q_mbit') or [])} Mbit)"
        )
        if A.case_id != B.case_id:
            label = f"case {A.case_id} vs {B.case_id} ({A.case.get('technique')})"
        diffs, rows = compare(A, B, prof)
        print(f"{label}: {'differs' if diffs else 'agrees'} (profile {prof.name})", file=out)
        if rows:
            print(f"  {'field':<24} {'A':>24} {'B':>24} {'change':>12}", file=out)
            for r in rows:
                print(f"  {r[0]:<24} {r[1]:>24} {r[2]:>24} {r[3]:>12}", file=out)
        for d in diffs:
            print(f"DIFF case {cid}: {d}", file=out)
        n_diff += bool(diffs)
    total = len(loaded) + len(alone)
    print(f"{total - n_diff} of {total} cases agree (profile {prof.name})", file=out)
    return 1 if n_diff else 0
