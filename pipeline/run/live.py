"""Rerun sinks of a case's recording (an Observer), the recording of a reliability search, and
replay from an archive.

``.rrd`` files are views, not archives (docs/design.md section 4): the MCAP is the record, and
:func:`replay` rebuilds the same recording from it.  What a case's recording shows (its
entities, timelines and blueprint) is :mod:`pipeline.run.scene`.  Logging never breaks a run:
the first exception inside the logger is one warning, after which the logger of that case is
inert.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid
import warnings
from pathlib import Path

import numpy as np

from pipeline.run import RERUN_SINKS
from pipeline.run.scene import (
    APP_ID,
    TIMELINE,
    SceneLogger,
    blueprint,
    log_verification,
    verification_blueprint,
)
from pipeline.store import safeio


def recording_id(case_id: str, replay: bool = False) -> str:
    """Deterministic recording id of a case (replays get their own)."""
    return str(
        uuid.uuid5(uuid.NAMESPACE_URL, f"pipeline:{case_id}:{'replay' if replay else 'live'}")
    )


def _new_stream(rid: str):
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=rid, send_properties=False)
    # only the sca_iteration timeline: no wall-clock log_time / log_tick, so identical runs
    # log identical data
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    # Rerun keeps the time of set_time per thread and recording id: a stream with the id of
    # one made earlier in this thread (the same case rebuilt again) starts with its last
    # times, so rows of sca_iteration 0 carried the last flight_segment
    rec.reset_time()
    return rec


class _CaseView:
    """The live logger of one case plus what its sink needs at the end."""

    def __init__(self, logger: SceneLogger, rec, rrd: Path | None):
        self.logger, self.rec, self.rrd = logger, rec, rrd

    def on_iterate(self, it):
        self.logger.on_iterate(it)

    def on_result(self, res):
        self.logger.on_result(res)

    def _close(self) -> None:
        try:
            self.rec.flush(timeout_sec=30.0)
            self.rec.disconnect()
        except Exception as e:
            if not self.logger._broken:
                warnings.warn(
                    f"live view of {self.logger.name}: closing failed: {e}",
                    RuntimeWarning,
                    stacklevel=2,
                )

    def finish(self) -> None:
        self._close()
        if self.rrd is not None:
            part = Path(str(self.rrd) + ".partial")
            try:
                if part.exists():
                    os.replace(part, self.rrd)
            except OSError as e:
                warnings.warn(f"live view: cannot rename {part}: {e}", RuntimeWarning, stacklevel=2)

    def abort(self) -> None:
        self._close()

    def on_start(self) -> None:
        """The :class:`pipeline.study.stage.Observer` start: the recording is open already."""

    def close(self, completed: bool) -> None:
        """The :class:`pipeline.study.stage.Observer` end: the ``.rrd`` is renamed into place only
        for a completed case."""
        if completed:
            self.finish()
        else:
            self.abort()


class LiveSession:
    """The sink of a run, chosen by the CLI (``--rerun``); makes one recording per case.

    ``save``: ``NAME.rrd`` beside each archive (via ``NAME.rrd.partial``); ``spawn``: a local
    viewer; ``connect``: the gRPC proxy at ``url`` (``rerun+http://HOST:PORT/proxy``);
    ``serve``: starts ``rerun --serve-web --bind 127.0.0.1`` (web viewer on
    http://127.0.0.1:9090, gRPC on 127.0.0.1:9876), left running after the run.
    """

    def __init__(
        self,
        mode: str = "save",
        url: str | None = None,
        grpc_port: int = 9876,
        web_port: int = 9090,
    ):
        if mode not in RERUN_SINKS:
            raise ValueError(
                f"--rerun {mode!r} is not allowed; expected one of {', '.join(RERUN_SINKS)}"
            )
        if mode == "connect" and not url:
            raise ValueError("--rerun connect needs a URL, e.g. rerun+http://127.0.0.1:9876/proxy")
        self.mode, self.url = mode, url
        self.grpc_port, self.web_port = grpc_port, web_port
        self._server: subprocess.Popen | None = None
        self._warned = False

    def serve_command(self) -> list[str]:
        """The web-viewer server command of ``serve`` (bound to 127.0.0.1 only)."""
        exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
        return [
            exe,
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
        ]

    def _start_server(self) -> None:
        if self._server is None:
            self._server = subprocess.Popen(
                self.serve_command(),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
            time.sleep(1.0)
            print(
                f"rerun web viewer: http://127.0.0.1:{self.web_port} "
                f"(server pid {self._server.pid}; stop it with kill {self._server.pid})"
            )

    def _attach(self, rec, bp, rrd: Path) -> Path | None:
        """Give ``rec`` this session's sink and its blueprint ``bp``; returns the ``.rrd``
        it is saved to (``save``: written as ``rrd.partial`` until the end), else None.  The
        blueprint is made active, not only the default: a viewer that opens the file (the web
        viewer, loading it by URL) shows its own automatic layout otherwise."""
        path = None
        if self.mode == "save":
            path = rrd
            part = Path(str(rrd) + ".partial")
            safeio.clear_name(part)  # stale, or a symlink: removed, never followed
            os.close(safeio.create_exclusive(part))
            rec.save(str(part))
        elif self.mode == "spawn":
            rec.spawn()
        else:  # connect, serve: the server of the run (started with its first case)
            if self.mode == "serve":
                self._start_server()
            rec.connect_grpc(
                self.url
                if self.mode == "connect"
                else f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
            )
        rec.send_blueprint(bp, make_active=True, make_default=True)
        return path

    def observer(self, case, archive_path: Path):
        """An observer for ``case`` (a :class:`pipeline.study.cases.Case`), or None if the sink is
        off, the case has no SCA iterations to show (a rate curve), or the sink is unusable
        (warned once; the run goes on)."""
        if self.mode == "off" or getattr(case, "kind", "sca") != "sca":
            return None
        try:
            rec = _new_stream(recording_id(case.case_id))
            rrd = self._attach(rec, blueprint(), Path(archive_path).with_suffix(".rrd"))
            rec.send_recording_name(
                f"{case.study}/{case.technique}_Q{case.Q_mbit:g}_{case.case_id}"
            )
            return _CaseView(SceneLogger(rec, case.scenario.to_dict(), name=case.case_id), rec, rrd)
        except Exception as e:
            if not self._warned:
                self._warned = True
                warnings.warn(
                    f"live view ({self.mode}) unavailable: {type(e).__name__}: {e}; "
                    f"archives are still written",
                    RuntimeWarning,
                    stacklevel=2,
                )
            return None

    def search_view(self, base, out: Path):
        """A recording of the reliability search of ``base`` (the margins chi_k and P(Q met)
        per UE at each step, :class:`SearchView`), or None when the sink is off or unusable.
        ``save``: ``<out>/<study>/reliability_<technique>_Q<Q>_<id>.rrd``."""
        if self.mode == "off":
            return None
        try:
            rec = _new_stream(recording_id(f"reliability:{base.case_id}"))
            rrd = self._attach(
                rec, search_blueprint(), Path(out) / base.study / search_rrd_name(base)
            )
            rec.send_recording_name(f"{base.study}/reliability {base.label()}")
            return SearchView(rec, rrd, base)
        except Exception as e:
            warnings.warn(
                f"live view of the search of {base.label()} unavailable: {type(e).__name__}: {e}",
                RuntimeWarning,
                stacklevel=2,
            )
            return None

    def close(self) -> None:
        """Nothing to tear down: a ``serve`` server stays up for the viewer (its pid was
        printed)."""


# ------------------------------------------------------------------- reliability searches

#: the timeline of a reliability search's recording: its plan-verify step
SEARCH_TIMELINE = "reliability_step"


def search_rrd_name(base) -> str:
    """The ``.rrd`` of the search of ``base`` in its study's folder (not an archive name)."""
    return f"reliability_{base.technique}_Q{base.Q_mbit:g}_{base.case_id}.rrd"


def search_blueprint():
    """Margins | P(Q met) with the target | energy and the search's log."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.TimeSeriesView(name="margin chi_k [Mbit]", origin="reliability/chi"),
            rrb.TimeSeriesView(name="P(Q met) per UE [-]", origin="reliability/p_met"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="energy E_tot [J]", origin="reliability/energy"),
                rrb.TextLogView(name="search", origin="reliability/log"),
            ),
        ),
        collapse_panels=True,
    )


class SearchView:
    """The recording of one reliability search (timeline :data:`SEARCH_TIMELINE`):

    * ``reliability/chi/ue<k>``: the margin chi_k the step planned with [Mbit]
    * ``reliability/p_met/ue<k>``: P(Q met) of UE k on the search's flights [-];
      ``reliability/p_met/target`` and ``.../stop_level`` the search's levels
    * ``reliability/energy``: E_tot of the step's plan [J]
    * ``reliability/log``: a line per step and the search's end

    Like every view it never breaks a run: its first error is one warning, then it is inert.
    """

    def __init__(self, rec, rrd: Path | None, base):
        self.rec, self.rrd, self.base = rec, rrd, base
        self._broken = False
        self._step = 0
        self._computed = False  # some step verified now (not all read from archives)

    def _guard(self, fn, *args) -> None:
        if self._broken:
            return
        try:
            fn(*args)
        except Exception as e:  # a view's failure of any kind
            self._broken = True
            warnings.warn(
                f"live view of the search of {self.base.label()} disabled after "
                f"{type(e).__name__}: {e}",
                RuntimeWarning,
                stacklevel=3,
            )

    def on_step(self, case, msg: dict, rel, how: str = "computed") -> None:
        """A step's plan verified on the search's flights (its verification ``msg``;
        ``how``: "computed" now or "cached")."""
        self._computed = self._computed or how != "cached"
        self._guard(self._log_step, case, msg, rel)

    def mark_computed(self) -> None:
        """Something of the search was computed now (its final check): the recording is
        replaced at its end, not kept as it was."""
        self._computed = True

    def _log_step(self, case, msg: dict, rel) -> None:
        import rerun as rr

        from pipeline.study.reliability import stop_level

        step = case.step or 0
        self._step = step
        rec = self.rec
        rec.set_time(SEARCH_TIMELINE, sequence=step)
        chi = case.solver.chi_per_ue(case.scenario.K)
        p = np.asarray(msg["p_met"], float)
        for k, c in enumerate(chi):
            rec.log(f"reliability/chi/ue{k + 1}", rr.Scalars(float(c)))
            rec.log(f"reliability/p_met/ue{k + 1}", rr.Scalars(float(p[k])))
        rec.log("reliability/p_met/target", rr.Scalars(float(rel.target)))
        rec.log("reliability/p_met/stop_level", rr.Scalars(stop_level(rel.target, rel.flights)))
        rec.log("reliability/energy", rr.Scalars(float(msg["energy_j"])))
        rec.log(
            "reliability/log",
            rr.TextLog(
                f"step {step}: chi = [{', '.join(f'{c:.4g}' for c in chi)}] Mbit, P(Q met) = "
                f"[{', '.join(f'{x:.3f}' for x in p)}], E_tot = {float(msg['energy_j']):.6g} J",
                level="INFO",
            ),
        )

    def finish(self, s) -> None:
        """The search ended (its :class:`pipeline.study.reliability.Search`): its outcome
        logged, the recording closed and the ``.rrd`` renamed into place."""
        self._guard(self._log_end, s)
        self._close(rename=True)

    def _log_end(self, s) -> None:
        import rerun as rr

        self.rec.set_time(SEARCH_TIMELINE, sequence=self._step)
        self.rec.log(
            "reliability/log",
            rr.TextLog(s.text(), level="INFO" if s.ok else "WARN"),
        )

    def abort(self) -> None:
        """The run stopped before the search ended: the ``.rrd`` stays ``.partial``."""
        self._close(rename=False)

    def _close(self, rename: bool) -> None:
        try:
            self.rec.flush(timeout_sec=30.0)
            self.rec.disconnect()
        except Exception as e:
            if not self._broken:
                warnings.warn(f"search view: closing failed: {e}", RuntimeWarning, stacklevel=2)
        if rename and self.rrd is not None:
            part = Path(str(self.rrd) + ".partial")
            try:
                if not self._computed and self.rrd.is_file():  # a rerun that made nothing
                    safeio.clear_name(part)  # new: the recording there is the same
                elif part.exists():
                    os.replace(part, self.rrd)
            except OSError as e:
                warnings.warn(
                    f"search view: cannot rename {part}: {e}", RuntimeWarning, stacklevel=2
                )


# --------------------------------------------------------------------------------- replay


def rrd_summary(path: Path, timeline: str = TIMELINE) -> dict[str, list[int]]:
    """Entities of the recording in an .rrd and the ``timeline`` values logged on each
    ([] for static entities; a duration timeline such as ``flight_time`` in ns).  Used to
    check replay against the live recording."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, set] = {}
    for chunk in RrdReader(str(path)).stream():
        s = out.setdefault(chunk.entity_path, set())
        if timeline in chunk.timeline_names:
            col = chunk.to_record_batch().column(timeline)
            if pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            s.update(int(v) for v in col.to_pylist() if v is not None)
    return {k: sorted(v) for k, v in sorted(out.items())}


def replay(archive: Path, save: Path | None = None, spawn: bool = False) -> int:
    """Rebuild a case's Rerun recording from its MCAP alone.  ``save``: write an .rrd there;
    ``spawn``: stream to a local viewer; neither: ``NAME.replay.rrd`` beside the archive.
    The recording is encoded in memory and written through an exclusively created temporary,
    renamed at the end.
    A verification archive replays to its delivered data
    (:func:`pipeline.run.scene.log_verification`) and, when the archive it verified lies in its
    study folder, that plan's flight.
    Returns 0; 1 when the logger failed (one warning); 2 if the archive is unusable (one-line
    error on stderr).  An OSError while writing (disk full, read-only folder) propagates after
    the temporary is removed."""
    from pipeline.store.archive import ArchiveError, read_archive

    archive = Path(archive)
    try:
        arch = read_archive(archive)
    except ArchiveError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    kind = arch.case.get("kind", "sca")
    if kind not in ("sca", "verify"):
        print(
            f"error: {archive}: a {kind!r} archive has no SCA iterations or verification to replay",
            file=sys.stderr,
        )
        return 2
    rec = _new_stream(recording_id(arch.case_id, replay=True))
    bp = blueprint() if kind == "sca" else verification_blueprint()
    if spawn:
        rec.spawn()
        rec.send_blueprint(bp, make_active=True, make_default=True)
        logger = _replay_into(rec, arch, archive)
    else:
        target = Path(save) if save is not None else archive.with_suffix(".replay.rrd")
        safeio.check_target(target)
        logger, data = _encoded(rec, bp, arch, archive)
        safeio.atomic_write_bytes(target, data)
        what = (
            f"{len(arch.records)} iterates"
            if kind == "sca"
            else f"the verification ({logger.plan_note})"
        )
        print(f"replayed {what} of {archive} -> {target}")
    if logger._broken:
        return 1
    return 0


def _encoded(rec, bp, arch, archive: Path) -> tuple[SceneLogger, bytes]:
    """The recording of ``arch`` encoded in memory (then written by the caller, so an OSError
    such as a full disk is ours to report, and the file is created exclusively and renamed,
    never through a link)."""
    stream = rec.binary_stream()
    rec.send_blueprint(bp, make_active=True, make_default=True)  # see LiveSession._attach
    logger = _replay_into(rec, arch, archive)
    return logger, b"".join(iter(lambda: stream.read(flush=True) or b"", b""))


def rebuild_rrd(archive: Path, root: Path | None = None) -> Path | None:
    """The ``save`` sink of a case computed elsewhere (a Dask worker): ``NAME.rrd`` beside the
    verified archive ``NAME.mcap``, rebuilt from the archive alone (the replay logs the
    same rows) under the live recording id, atomically (:mod:`pipeline.store.safeio`).
    Returns the path, or None for an archive with no SCA iterations (a rate curve)."""
    from pipeline.store.archive import read_archive

    archive = Path(archive)
    arch = read_archive(archive)
    if arch.case.get("kind", "sca") != "sca":
        return None
    rec = _new_stream(recording_id(arch.case_id))
    _logger, data = _encoded(rec, blueprint(), arch, archive)
    return safeio.atomic_write_bytes(archive.with_suffix(".rrd"), data, root)


def _replay_into(rec, arch, archive: Path) -> SceneLogger:
    """Log ``arch`` to ``rec`` (a case: every iterate and the result; a verification: the
    scene, the verified plan's flight when its archive lies beside the verification, and the
    delivered data); flush and disconnect."""
    c = arch.case
    if c.get("kind", "sca") == "verify":
        rec.send_recording_name(
            f"{c.get('study')}/{c.get('technique')} verification {arch.case_id} (replay)"
        )
        logger = SceneLogger(rec, arch.scenario, name=f"replay of {archive.name}", iterates=False)
        plan, logger.plan_note = _verified_plan(arch, archive)
        if plan is not None:
            logger.on_flight(plan, static_plan=True)
        logger._guard(
            log_verification, rec, arch.verification, f"{archive.name}: {logger.plan_note}"
        )
    else:
        rec.send_recording_name(f"{c.get('study')}/{c.get('technique')} {arch.case_id} (replay)")
        logger = SceneLogger(rec, arch.scenario, name=f"replay of {archive.name}")
        for it in arch.records:
            logger.on_iterate(it)
        if arch.result is not None:
            logger.on_result(arch.result)
    rec.flush(timeout_sec=60.0)
    rec.disconnect()
    return logger


def _verified_plan(arch, archive: Path):
    """The Result of the case a verification archive verified, read from the study folder
    that holds the verification (``<study>/verify/NAME.mcap`` -> ``<study>/<source>``) when it
    is there and is the archive verified (its digest); else None.  Returns (result, a note
    saying which)."""
    from pipeline.store.archive import ArchiveError, read_archive

    name = str(arch.case.get("source_archive", ""))
    src = archive.parent.parent / name
    if not name or Path(name).name != name or not (src.is_file() or src.is_symlink()):
        return None, f"the plan's archive {name or '(unnamed)'} is not beside it: no flight"
    if src.is_symlink():  # like every reader of a study folder: a link is not its archive
        return None, f"{name} is a symbolic link, not the archive verified: no flight"
    try:
        plan = read_archive(src)
    except ArchiveError as e:
        return None, f"the plan's archive is unusable ({e}): no flight"
    if plan.integrity.get("sha256") != arch.case.get("source_sha256"):
        return None, f"{name} is not the archive verified (another digest): no flight"
    if plan.result is None:
        return None, f"{name} has no result: no flight"
    return plan.result, f"the flight of {name}"
