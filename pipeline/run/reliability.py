"""The reliability searches of a run (``[reliability]``; pipeline/study/reliability.py).

:class:`Searches` drives one search per case of each study that has a ``[reliability]``
section.  The sweep (:mod:`pipeline.run.sweep`) computes the cases, one after another or on
Dask; each time one of a search's cases is finished, :meth:`Searches.on_finished` reads its
archived Result, verifies it here (:func:`pipeline.run.verify.verify_case`: an ordinary
verification archive under ``<out>/<study>/verify/``, cached by its id), sends both to the
search, and returns the search's next case, which the sweep queues like any other.  Every
step is thus an ordinary case and an ordinary verification, cached by id: a rerun reaches
the same cases and reuses them, and an interrupted search goes on where it stopped.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.store import archive as _archive
from pipeline.store.casestore import Claim
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case, verification_path
from pipeline.study.reliability import Plan, Planned, Search, Step, Verify, search

#: how long a search waits for another run that is writing the same verification [s] (a
#: verification of 100,000 flights, the limit, takes up to about 3 minutes)
VERIFY_WAIT_S = 600.0
BUSY_POLL_S = 0.5


def _fmt(v, digits: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in np.atleast_1d(v)) + "]"


class Searches:
    """The searches of ``studies`` (those with ``[reliability]``) over their cases
    ``per_study`` (study name -> its cases, step 0 of each search), under ``out``.
    ``live``: the run's :class:`pipeline.run.live.LiveSession` or None (a recording of the
    margins and P(Q met) per step for each search)."""

    def __init__(self, studies, per_study: dict, out: Path, force: bool, live=None, log=print):
        self.out, self.force, self.log, self.live = Path(out), force, log, live
        #: (study, case id) -> (generator, study, base case): searches waiting for that case
        self.waiting: dict[tuple, tuple] = {}
        self.done: dict[tuple, Search] = {}  # (study, base case id) -> its search
        #: (study, base case id) -> base case, of the searches being driven now (verifying)
        self.active: dict[tuple, Case] = {}
        self.views: dict[tuple, Any] = {}  # (study, base case id) -> its SearchView
        #: case id -> (metadata, Result) of a plan just read, for its verification (read once)
        self._read: dict[str, tuple] = {}
        self.studies = {st.name: st for st in studies if st.reliability is not None}
        #: study -> its searches' base case ids, in the study's case order (run.json's order)
        self.order: dict[str, list[str]] = {}
        for st in self.studies.values():
            self.order[st.name] = [c.case_id for c in per_study[st.name]]
            for c in per_study[st.name]:
                gen = search(c, st.reliability)
                first = next(gen)
                assert isinstance(first, Plan) and first.case.case_id == c.case_id
                self.waiting[(st.name, c.case_id)] = (gen, st, c)

    def on_finished(self, case: Case, o) -> list[Case]:
        """``case`` (of study ``case.study``) is finished with Outcome ``o``: the next cases
        of the searches that waited for it (none when none did, or the search ended)."""
        key = (case.study, case.case_id)
        if key not in self.waiting:
            return []
        gen, st, base = self.waiting.pop(key)
        answer: Planned | None
        if o.outcome is None:  # busy in another run: no plan yet (the search is unfinished)
            self.log(f"{st.name}: {case.label()}: {o.message}", file=sys.stderr)
            answer = None
        elif o.outcome == _outcomes.CONVERGED:
            try:
                meta, result = _archive.read_verified(Path(o.archive))
                self._read[case.case_id] = (meta, result)
            except _archive.ArchiveError as e:
                self.log(f"{st.name}: {case.label()}: cannot read it: {e}", file=sys.stderr)
                answer = None
            else:
                answer = Planned(o.outcome, o.message, result)
        else:
            answer = Planned(o.outcome, o.message)
        self.active[(st.name, base.case_id)] = base  # kept if a Ctrl-C stops it here
        more = self._drive(gen, st, base, answer)
        self.active.pop((st.name, base.case_id), None)
        return more

    def _drive(self, gen, st, base: Case, answer) -> list[Case]:
        while True:
            try:
                req = gen.send(answer)
            except StopIteration as stop:
                self._ended(st, base, stop.value)
                return []
            if isinstance(req, Plan):
                self.waiting[(st.name, req.case.case_id)] = (gen, st, base)
                return [req.case]
            assert isinstance(req, Verify)
            answer = self._verify(st, base, req)

    def _verify(self, st, base: Case, req: Verify):
        """The verification message of ``req`` (computed, or its archive's), or None when it
        cannot be had (the search ends incomplete, the line says why)."""
        from pipeline.run.verify import verify_case

        path = req.case.path(self.out)
        claim = None
        try:
            # the plan read by on_finished (this study's archive of it, a link of the one
            # computed), else read here (the final check of an earlier step)
            got = self._read.pop(req.case.case_id, None)
            meta, res = got if got is not None else _archive.read_verified(path)
            # claimed like a case, so that two runs at once verify it once: the other waits
            # here, then reads what this one archived
            claim = Claim(self.out, verification_path(req.case, req.settings, self.out).stem, True)
            waited = 0.0
            while True:
                try:
                    msg, how = verify_case(
                        req.case, meta, res, req.settings, self.out, self.force, role=req.role
                    )
                    break
                except _archive.ArchiveBusy:  # another run is writing it: wait, then reuse
                    if waited >= VERIFY_WAIT_S:
                        raise
                    time.sleep(BUSY_POLL_S)
                    waited += BUSY_POLL_S
        except Exception as e:  # busy, unreadable, a failed simulation: this search only
            self.log(
                f"{st.name}: {req.case.label()}: not verified ({type(e).__name__}: {e}); "
                f"the search is unfinished, run the study again",
                file=sys.stderr,
            )
            return None
        finally:
            if claim is not None:
                claim.release()
        p = np.asarray(msg["p_met"], float)
        what = "search" if req.role == "search" else "fresh"
        self.log(
            f"{st.name}: {req.case.label()} verified on the {what} flights [{how}]: chi = "
            f"{_fmt(req.case.solver.chi_per_ue(req.case.scenario.K))} Mbit, P(Q met) "
            f"{_fmt(p, 3)}"
        )
        view = self._view(st, base)
        if req.role == "search":
            view.on_step(req.case, msg, st.reliability, how)
        elif how != "cached":
            view.mark_computed()  # a new final check: the recording's end is new
        return msg

    def _view(self, st, base: Case):
        key = (st.name, base.case_id)
        if key not in self.views:
            v = self.live.search_view(base, self.out) if self.live is not None else None
            self.views[key] = v if v is not None else _NoView()
        return self.views[key]

    def _ended(self, st, base: Case, s: Search) -> None:
        self.done[(st.name, base.case_id)] = s
        self.active.pop((st.name, base.case_id), None)  # ended, even if a Ctrl-C comes now
        v = self.views.pop((st.name, base.case_id), None)
        if v is not None:
            v.finish(s)
        self.log(f"{st.name}: {base.label()}: {summary(s)}")

    # ------------------------------------------------------------------ the end
    def of_study(self, name: str) -> list[Search]:
        return [s for (st, _), s in self.done.items() if st == name]

    def unfinished(self, name: str) -> int:
        """Searches of study ``name`` without an end (a case not finished: interrupted)."""
        bases = {b.case_id for (st, _), (_, _, b) in self.waiting.items() if st == name}
        bases |= {b for st, b in self.active if st == name}  # stopped while verifying
        return len(bases - {b for st, b in self.done if st == name})

    def record(self, name: str) -> list[dict]:
        """The ``searches`` of ``run.json``: one entry per finished search, then one per
        search without an end (interrupted: outcome ``incomplete``, the next run goes on)."""
        got = {s.base.case_id: search_record(s) for s in self.of_study(name)}
        bases = {b.case_id: b for (st, _), (_, _, b) in self.waiting.items() if st == name}
        bases.update({b.case_id: b for (st, _), b in self.active.items() if st == name})
        for cid, b in bases.items():
            got.setdefault(
                cid,
                {
                    "case_id": b.case_id,
                    "technique": b.technique,
                    "Q_mbit": b.Q_mbit,
                    "outcome": _outcomes.INCOMPLETE,
                    "outcome_text": "incomplete: the run stopped before this search ended "
                    "(the next run goes on from its archived steps)",
                    "chosen_step": None,
                    "ended_by": "",
                    "steps": [],  # those archived are followed again by the next run
                    "check": None,
                },
            )
        return [got[c] for c in self.order.get(name, []) if c in got]

    def close(self) -> None:
        for v in self.views.values():
            v.abort()
        self.views.clear()


class _NoView:
    def on_step(self, case, msg, rel, how="computed") -> None:
        pass

    def mark_computed(self) -> None:
        pass

    def finish(self, s) -> None:
        pass

    def abort(self) -> None:
        pass


def summary(s: Search) -> str:
    """A search in one line: how it ended, its steps, margins, energy and P(Q met)."""
    f = s.final
    first = s.steps[0] if s.steps else None
    bits = [s.text()]
    if f is not None:
        n = len(s.steps)
        bits.append(
            f"{n} step{'s' if n != 1 else ''}, chi = {_fmt(f.chi_mbit)} Mbit, E = "
            f"{f.energy_j:.6g} J"
            + (
                f" ({100 * (f.energy_j / first.energy_j - 1):+.2f} % over step 0)"
                if first is not None and first.energy_j
                else ""
            )
        )
    return "; ".join(bits)


def search_record(s: Search) -> dict:
    """A search as plain data (run.json)."""

    def step(x: Step) -> dict:
        return {
            "step": x.index,
            "case_id": x.case.case_id,
            "archive": x.case.filename,
            "chi_mbit": list(x.chi_mbit),
            "outcome": x.outcome,
            "energy_j": x.energy_j,
            "p_met": None if x.p_met is None else x.p_met.tolist(),
        }

    c = s.check
    return {
        "case_id": s.base.case_id,
        "technique": s.base.technique,
        "Q_mbit": s.base.Q_mbit,
        "outcome": s.outcome,
        "outcome_text": s.text(),
        "chosen_step": s.chosen,
        "ended_by": s.ended_by,
        "steps": [step(x) for x in s.steps],
        "check": None
        if c is None
        else {
            "case_id": c.case.case_id,
            "flights": c.flights,
            "p_met": c.p_met.tolist(),
            "wilson_lower": c.lower.tolist(),
            "wilson_upper": c.upper.tolist(),
        },
    }
