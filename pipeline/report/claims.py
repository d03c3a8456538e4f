"""The paper's claims of Sec. V checked against our archives, each with numbers and a verdict.

Every threshold below is fixed in advance with its reason and never adjusted to the data:

* ``SPEED_RTOL = 5 %``: "constant speed V_e" (Fig. 4).  The energy per metre P(V)/V is flat at
  its minimum (a 5 % speed error costs ~0.2 % energy), so the SCA's stopping rule
  (epsilon = 1e-4 relative energy) does not pin the speed tighter than a few per cent.
* straight line: every vertex within ``Delta_max`` (the path discretisation step) of q_0 -> q_F.
* trajectory shift: the mean distance to the UEs may not grow by more than Delta_max / 2
  from one Q to the next, and must fall by more than Delta_max from the lowest to the highest Q.
* slowing down: the mean speed (path length / mission time) at the highest Q is below that at
  the lowest Q.  Hovering: at the highest Q at least half of the mission time is flown at
  V < V_e / 4 (a UAV that "communicates on a fixed location").
* all techniques equal at low Q: energies within ``EQUAL_RTOL = 1 %`` of each other.
* ordering general <= matching <= no IRS: up to the SCA stopping tolerance epsilon (relative),
  read from the archived solver options.
* low complexity close to matching at high Q: gap at the highest Q at most ``CLOSE_RTOL = 5 %``
  ("marginal performance loss").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.power import segment_lengths, speeds
from pipeline.report.geometry import distance_from_line, distance_to_points, hausdorff
from pipeline.report.sources import CaseData

SPEED_RTOL = 0.05
EQUAL_RTOL = 0.01
CLOSE_RTOL = 0.05
SLOW_FRACTION_OF_VE = 0.25
SLOW_TIME_SHARE = 0.5

PASS, DIFFERS, NO_DATA = "PASS", "DIFFERS", "NO DATA"


@dataclass(frozen=True)
class Claim:
    """One claim: what the paper says, what our data show (with numbers), and the verdict."""

    figure: str
    paper: str
    ours: str
    verdict: str  # PASS | DIFFERS | NO DATA


def _verdict(ok: bool) -> str:
    return PASS if ok else DIFFERS


def _by_q(cases: list[CaseData], technique: str) -> list[CaseData]:
    return sorted((c for c in cases if c.technique == technique), key=lambda c: c.Q_mbit)


def straight_line_at_ve(matching: list[CaseData]) -> Claim:
    """Fig. 4 text: for the smallest Q the speed is constant at V_e (and the path straight)."""
    paper = "Fig. 3-4: for the smallest Q the path is a straight line flown at constant V_e"
    cs = _by_q(matching, "matching")
    if not cs:
        return Claim("fig4", paper, "no archived IRS matching case", NO_DATA)
    c = cs[0]
    sc = c.scenario
    v_e = c.V_e
    V = speeds(c.result.q_m, c.result.T_s, idle=np.nan)
    moving = np.isfinite(V) & (segment_lengths(c.result.q_m) > 0)
    dev = float(np.max(np.abs(V[moving] - v_e))) if moving.any() else float("nan")
    lateral = float(np.max(distance_from_line(c.result.q_m, sc["q_0"], sc["q_F"])))
    ok = bool(dev <= SPEED_RTOL * v_e and lateral <= float(sc["Delta_max"]))
    ours = (
        f"Q = {c.Q_mbit:g} Mbit: speed {np.nanmin(V[moving]):.2f}..{np.nanmax(V[moving]):.2f} m/s, "
        f"max |V_n - V_e| = {dev:.3f} m/s ({100 * dev / v_e:.2f} % of V_e = {v_e:.2f} m/s; "
        f"limit {100 * SPEED_RTOL:g} %); max distance from the line q_0-q_F {lateral:.2f} m "
        f"(limit Delta_max = {float(sc['Delta_max']):g} m)"
    )
    return Claim("fig4", paper, ours, _verdict(ok))


def shift_towards_ues(matching: list[CaseData]) -> Claim:
    """Fig. 3 text: the trajectory shifts towards the UEs as Q grows."""
    paper = "Fig. 3: as Q grows the trajectory steadily shifts towards the UEs"
    cs = _by_q(matching, "matching")
    if len(cs) < 2:
        return Claim("fig3", paper, f"{len(cs)} archived IRS matching case(s); need 2", NO_DATA)
    d = [float(np.mean(distance_to_points(c.result.q_m, c.scenario["q_U"]))) for c in cs]
    step = float(cs[0].scenario["Delta_max"])
    rises = [d[i + 1] - d[i] for i in range(len(d) - 1)]
    ok = max(rises) <= step / 2 and d[-1] < d[0] - step
    series = ", ".join(f"{c.Q_mbit:g}: {x:.1f}" for c, x in zip(cs, d, strict=True))
    ours = (
        f"mean over UEs of the closest approach [m] by Q [Mbit]: {series}; largest rise "
        f"between consecutive Q {max(rises):+.2f} m (limit +{step / 2:g} m)"
    )
    return Claim("fig3", paper, ours, _verdict(ok))


def _speed_profile(cs: list[CaseData]):
    """Per case: mean speed (path length / mission time) [m/s] and the share of the mission
    time flown below V_e / 4 [-]."""
    v_e = cs[0].V_e
    mean_v, slow_share = [], []
    for c in cs:
        T = np.asarray(c.result.T_s, float)
        V = speeds(c.result.q_m, T, idle=np.nan)
        mean_v.append(float(segment_lengths(c.result.q_m).sum() / T.sum()))
        slow = np.nan_to_num(V, nan=0.0) < SLOW_FRACTION_OF_VE * v_e
        slow_share.append(float(T[slow].sum() / T.sum()))
    return v_e, mean_v, slow_share


def slows_down(matching: list[CaseData]) -> Claim:
    """Figs. 4-5 text: as Q grows the UAV slows down."""
    paper = "Fig. 4-5: as Q grows the UAV slows down"
    cs = _by_q(matching, "matching")
    if len(cs) < 2:
        return Claim("fig4-5", paper, f"{len(cs)} archived IRS matching case(s); need 2", NO_DATA)
    v_e, mean_v, _ = _speed_profile(cs)
    v_me = cs[0].V_me
    rises = max(mean_v[i + 1] - mean_v[i] for i in range(len(mean_v) - 1))
    series = ", ".join(f"{c.Q_mbit:g}: {v:.2f}" for c, v in zip(cs, mean_v, strict=True))
    ours = (
        f"mean speed (path length / mission time) [m/s] by Q [Mbit]: {series}; "
        f"V_e = {v_e:.2f}, V_me (minimum power) = {v_me:.2f} m/s; largest rise between "
        f"consecutive Q {rises:+.2f} m/s (PASS: lower at the highest Q than at the lowest)"
    )
    return Claim("fig4-5", paper, ours, _verdict(mean_v[-1] < mean_v[0]))


def hovers(matching: list[CaseData]) -> Claim:
    """Figs. 4-5 text: at high Q the UAV communicates from fixed locations (hovers)."""
    paper = "Fig. 4-5: at high Q the UAV communicates on a fixed location (hovers)"
    cs = _by_q(matching, "matching")
    if not cs:
        return Claim("fig4-5", paper, "no archived IRS matching case", NO_DATA)
    v_e, _, slow_share = _speed_profile(cs)
    series = ", ".join(
        f"{c.Q_mbit:g}: {100 * s:.0f} %" for c, s in zip(cs, slow_share, strict=True)
    )
    ours = (
        f"share of mission time below V_e/4 = {v_e / 4:.1f} m/s by Q [Mbit]: {series} "
        f"(PASS: >= {100 * SLOW_TIME_SHARE:g} % at the highest Q)"
    )
    return Claim("fig4-5", paper, ours, _verdict(slow_share[-1] >= SLOW_TIME_SHARE))


def equal_at_low_q(cases: list[CaseData]) -> Claim:
    """Fig. 6 text: at a low data constraint all techniques give the same trajectory."""
    paper = "Fig. 6: for a low data constraint all techniques converge to the same trajectory"
    if not cases:
        return Claim("fig6", paper, "no archived cases", NO_DATA)
    Q = min(c.Q_mbit for c in cases)
    here = [c for c in cases if c.Q_mbit == Q]
    if len(here) < 2:
        return Claim("fig6", paper, f"one technique archived at Q = {Q:g} Mbit", NO_DATA)
    E = np.array([c.result.energy_j for c in here])
    spread = float((E.max() - E.min()) / E.min())
    hd = max(hausdorff(a.result.q_m, b.result.q_m) for a in here for b in here)
    energies = ", ".join(f"{c.technique} {c.result.energy_j:.2f} J" for c in here)
    ours = (
        f"Q = {Q:g} Mbit: {energies}; relative spread {100 * spread:.3f} % (limit "
        f"{100 * EQUAL_RTOL:g} %); largest distance between two trajectories {hd:.2f} m"
    )
    return Claim("fig6", paper, ours, _verdict(spread <= EQUAL_RTOL))


def _epsilon(c: CaseData) -> float:
    return float((c.archive.case.get("solver") or {}).get("epsilon", 1e-4))


def ordering(cases: list[CaseData]) -> Claim:
    """Fig. 7 text: general is a lower bound; matching beats no IRS (per Q)."""
    paper = "Fig. 7: E(general) <= E(matching) <= E(no IRS) at every Q"
    Qs = sorted({c.Q_mbit for c in cases})
    rows, worst, n_ok, n = [], 0.0, 0, 0
    for Q in Qs:
        e = {c.technique: c for c in cases if c.Q_mbit == Q}
        if not all(t in e for t in ("general", "matching", "no_irs")):
            continue
        n += 1
        g, m, z = (e[t].result.energy_j for t in ("general", "matching", "no_irs"))
        tol = max(_epsilon(e[t]) for t in ("general", "matching", "no_irs"))
        v1, v2 = (g - m) / m, (m - z) / z  # > 0: the claimed order is violated
        worst = max(worst, v1, v2)
        good = v1 <= tol and v2 <= tol
        n_ok += good
        if not good:
            rows.append(f"Q = {Q:g} Mbit: general {g:.1f}, matching {m:.1f}, no IRS {z:.1f} J")
    if n == 0:
        return Claim("fig7", paper, "no Q with general, matching and no IRS archived", NO_DATA)
    ours = (
        f"order holds at {n_ok} of {n} Q values (tolerance: the SCA epsilon, relative); "
        f"largest violation {100 * worst:+.3f} %" + ("; " + "; ".join(rows) if rows else "")
    )
    return Claim("fig7", paper, ours, _verdict(n_ok == n))


def low_complexity_gap(cases: list[CaseData], technique: str = "low_complexity") -> Claim:
    """Fig. 7 text: low complexity has a marginal loss w.r.t. matching at high Q
    (``technique``: Algorithm 2, or another technique judged in its place)."""
    paper = (
        "Fig. 7: low complexity loses a little at low Q (constant speed) and is close to "
        "IRS matching at high Q"
    )
    gaps = []
    for Q in sorted({c.Q_mbit for c in cases}):
        e = {c.technique: c.result.energy_j for c in cases if c.Q_mbit == Q}
        if technique in e and "matching" in e:
            gaps.append((Q, (e[technique] - e["matching"]) / e["matching"]))
    if not gaps:
        return Claim("fig7", paper, f"no Q with both {technique} and matching archived", NO_DATA)
    series = ", ".join(f"{Q:g}: {100 * g:+.2f} %" for Q, g in gaps)
    ours = (
        f"(E_{technique} - E_matching) / E_matching by Q [Mbit]: {series}; at the "
        f"highest Q {100 * gaps[-1][1]:+.2f} % (limit {100 * CLOSE_RTOL:g} %)"
    )
    return Claim("fig7", paper, ours, _verdict(abs(gaps[-1][1]) <= CLOSE_RTOL))


def paper_claims(
    matching: list[CaseData], low_high: list[CaseData], sweep: list[CaseData]
) -> list[Claim]:
    """Every claim: ``matching`` = the Fig. 3-5 cases, ``low_high`` = the Fig. 6 cases,
    ``sweep`` = the Fig. 7 cases (any may be empty: the claim then says NO DATA)."""
    return [
        straight_line_at_ve(matching),
        shift_towards_ues(matching),
        slows_down(matching),
        hovers(matching),
        equal_at_low_q(low_high),
        ordering(sweep),
        low_complexity_gap(sweep),
    ]


def outcome_notes(cases: list[CaseData]) -> list[str]:
    """One line per distinct case whose result did not converge to a feasible result
    (:mod:`pipeline.study.outcomes`): its outcome in words, e.g. which constraint of the original
    problem it misses and by how much."""
    seen, out = set(), []
    for c in cases:
        if c.case_id in seen or c.ok:
            continue
        seen.add(c.case_id)
        out.append(f"{c.study}: {c.label()}: {c.verdict.detail()}")
    return out
