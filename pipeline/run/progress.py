"""Progress of a sweep: a bar per study on stderr, fed by an observer of each case's iterates.

:class:`Progress` lives in the process that runs the sweep.  It knows every study's cases
(by case id: a case shared by several studies advances all their bars) and receives three
events: a case started, a case reached SCA iteration ``l`` with energy ``E`` [J], a case
ended.  On a terminal (stderr is a TTY) it redraws one plain-text line with ``\\r``::

    fig7 [######------] 16/32  matching Q=200 it 14 E=3401.2 J | general Q=150 it 3 E=2301.0 J

otherwise (a log file, CI) it writes one line per event.  The one-line result of each finished
case goes to stdout through :meth:`Progress.result_line`, which clears the bar first.

Worker processes cannot call the client's object: :class:`ProgressObserver` (an Observer of
``pipeline.study.stage``) sends the events to a callable, which is either :meth:`Progress.event`
(same process) or a Dask worker's ``log_event`` on the run's topic, which the scheduler
forwards to the client's :meth:`Progress.event` (:mod:`pipeline.run.executor`).
"""

from __future__ import annotations

import shutil
import sys
import threading
import time

from pipeline.study.outcomes import judge_result

#: TTY redraws at most this often [s] (iteration events can come faster)
REDRAW_S = 0.1


class ProgressObserver:
    """Observer of one case: sends ``("iter", case_id, iteration, energy_j)`` for each Iterate
    and ``("result", case_id, iterations, energy_j, outcome)`` for the Result to ``send``
    (``outcome``: :meth:`pipeline.study.outcomes.Verdict.detail` of the Result)."""

    def __init__(self, case_id: str, send):
        self.case_id = case_id
        self.send = send

    def on_start(self) -> None:
        """The case is being computed (not found in the cache)."""
        self.send(("start", self.case_id))

    def on_iterate(self, it) -> None:
        self.send(("iter", self.case_id, int(it.iteration), float(it.energy_j)))

    def on_result(self, res) -> None:
        self.send(
            (
                "result",
                self.case_id,
                int(res.iterations),
                float(res.energy_j),
                judge_result(res).detail(),
            )
        )

    def close(self, completed: bool) -> None:
        """Nothing to release: the sweep reports the case's outcome ("done")."""


class Progress:
    """Bars for ``studies``: a dict study name -> list of (case_id, label) in study order.

    ``stream``: where the bar goes (default stderr); ``tty``: force the redraw mode (default:
    ``stream.isatty()``); ``out``: where result lines go (default stdout).  Thread-safe.
    """

    def __init__(
        self,
        studies: dict,
        stream=None,
        tty: bool | None = None,
        out=None,
        width: int | None = None,
    ):
        self.stream = stream if stream is not None else sys.stderr
        self.out = out if out is not None else sys.stdout
        self.tty = bool(self.stream.isatty()) if tty is None else tty
        self.width = width
        self.studies = {name: [cid for cid, _ in cases] for name, cases in studies.items()}
        self.labels = {cid: lab for cases in studies.values() for cid, lab in cases}
        self.done: set[str] = set()
        self.running: dict[str, str] = {}  # case id -> "it 14 E=3401.2 J"
        self._lock = threading.RLock()
        self._drawn = 0  # characters of the bar currently on the terminal
        self._last_draw = 0.0

    def add(self, study: str, cid: str, label: str) -> None:
        """A case that joins ``study`` during the run (the next step of a reliability
        search): its bar's total grows by one."""
        with self._lock:
            if cid not in self.studies.setdefault(study, []):
                self.studies[study].append(cid)
            self.labels[cid] = label

    # ------------------------------------------------------------------- events
    def event(self, ev: tuple) -> None:
        """Handle ``("start", cid)``, ``("iter", cid, l, E)``, ``("result", cid, l, E,
        outcome)``, ``("done", cid)``."""
        kind, cid = ev[0], ev[1]
        with self._lock:
            if kind != "done" and cid in self.done:
                return  # a worker's late event, after its case was reported done
            if kind == "start":
                self.running[cid] = "started"
                self._emit(cid, "started", force=True)
            elif kind in ("iter", "result"):
                it, e = ev[2], ev[3]
                state = f"it {it} E={e:.1f} J" + (f" (result: {ev[4]})" if kind == "result" else "")
                self.running[cid] = state
                self._emit(cid, state, force=kind == "result")
            elif kind == "done":
                was_running = self.running.pop(cid, None) is not None
                self.done.add(cid)
                if was_running or self.tty:  # a cached case: its result line says it all
                    self._emit(cid, "done", force=True)

    def result_line(self, text: str) -> None:
        """Print a finished case's line to ``out`` (stdout), keeping the bar below it."""
        with self._lock:
            self._clear()
            print(text, file=self.out, flush=True)
            self._draw(force=True)

    def result_line_to(self, text: str, file=None) -> None:
        """:meth:`result_line`, or to ``file`` (stderr) with the bar kept below it: a
        ``log`` function for what happens between cases (a reliability search's steps)."""
        if file is None:
            self.result_line(text)
            return
        with self._lock:
            self._clear()
            print(text, file=file, flush=True)
            self._draw(force=True)

    def close(self) -> None:
        """Leave the final bar on its own line (TTY) so the next output starts clean."""
        with self._lock:
            if self.tty and self._drawn:
                self._draw(force=True)
                self.stream.write("\n")
                self.stream.flush()
                self._drawn = 0

    # ------------------------------------------------------------------ drawing
    def counts(self, study: str) -> tuple[int, int]:
        """(finished, total) cases of ``study``."""
        ids = self.studies[study]
        return sum(c in self.done for c in ids), len(ids)

    def bar_text(self) -> str:
        """The one-line view: every unfinished study's bar, then the running cases."""
        parts = []
        names = list(self.studies)
        for name in names:
            n, total = self.counts(name)
            if len(names) > 1 and n == total:
                continue
            w = 12 if len(names) == 1 else 6
            fill = int(round(w * n / total)) if total else w
            parts.append(f"{name} [{'#' * fill}{'-' * (w - fill)}] {n}/{total}")
        if not parts:
            parts.append(f"all {len(names)} studies done")
        running = [f"{self.labels.get(c, c)} {s}" for c, s in self.running.items()]
        return "  ".join(parts) + (("  " + " | ".join(running)) if running else "")

    def _studies_of(self, cid: str) -> str:
        names = [n for n, ids in self.studies.items() if cid in ids]
        bits = []
        for n in names:
            k, total = self.counts(n)
            bits.append(f"{n} {k}/{total}")
        return ", ".join(bits)

    def _emit(self, cid: str, state: str, force: bool) -> None:
        if self.tty:
            self._draw(force)
        else:
            self.stream.write(
                f"{self._studies_of(cid)}: {self.labels.get(cid, cid)} {cid}: {state}\n"
            )
            self.stream.flush()

    def _cols(self) -> int:
        return self.width or max(shutil.get_terminal_size((100, 20)).columns - 1, 20)

    def _clear(self) -> None:
        if self.tty and self._drawn:
            self.stream.write("\r" + " " * self._drawn + "\r")
            self.stream.flush()
            self._drawn = 0

    def _draw(self, force: bool = False) -> None:
        if not self.tty:
            return
        now = time.monotonic()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        text = self.bar_text()[: self._cols()]
        pad = max(self._drawn - len(text), 0)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        self._drawn = len(text)
