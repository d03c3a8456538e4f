"""Cases on dask.distributed: an embedded LocalCluster, a running scheduler or a batch
system's jobs (docs/design.md section 10).

:func:`open_client` starts a ``LocalCluster`` of ``jobs`` worker processes, one thread each
(Clarabel and numpy are not to be oversubscribed), or connects to a scheduler
(``tcp://host:8786``); :func:`open_jobqueue` starts a dask-jobqueue cluster (Slurm; PBS and
SGE untested) whose scheduler runs in this process and whose workers are batch jobs of one
process and one thread each, cancelled when the session closes.  :func:`run_on_dask`
computes the distinct cases of a sweep there:

* the cache check and the claim of each case id (``<out>/.claims/<id>.lock``) happen here, in
  the client, before a case is submitted, so two runs into one ``--out`` never compute a case
  twice; a case another run holds is waited for at the end;
* a worker computes the case in a private temporary folder (:func:`compute_on_worker`: no
  shared file system) and returns the archive's bytes with its outcome; the client verifies
  them as the file they will be (CRCs, content digest, case id, code fingerprint:
  :func:`pipeline.store.archive.read_verified`) and only then writes them atomically under ``out``
  (:mod:`pipeline.store.safeio`); the outcome is judged again from the verified archive;
* ``--rerun save``: the ``.rrd`` is rebuilt here from the archive
  (:func:`pipeline.run.live.rebuild_rrd`); ``spawn``/``connect`` stream from the workers;
* progress events go from the workers through the scheduler (``Worker.log_event`` on a topic
  of this run, ``Client.subscribe_topic``) to the bar, on a LocalCluster and a remote
  scheduler alike; every ``start`` event counts an attempt;
* a worker lost mid-case (``kill -9``, out of memory) makes the scheduler run the case again
  on another worker, up to :data:`WORKER_LOSSES_ALLOWED` losses; one more and the case is
  recorded ``failed`` with that reason (``KilledWorker``), and the others go on;
* the longest cases (estimated) are submitted first, with that priority, and at most a few
  per worker thread are in flight, so Ctrl-C cancels the pending futures, starts no new case
  and stops at once.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import secrets
import signal
import time
import warnings
from collections import Counter, deque
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.run.runner import (
    Outcome,
    archive_fingerprint,
    case_base,
    default_stage,
    run_case,
    sigint_deferred,
    stage_fingerprint,
)
from pipeline.store import archive as _archive
from pipeline.store import safeio
from pipeline.store.casestore import Busy, CaseStore, Found
from pipeline.study import outcomes as _outcomes
from pipeline.study.cases import Case
from pipeline.study.stage import Stage

#: the environment variable read when ``--scheduler`` is not given
SCHEDULER_ENV = "PIPELINE_SCHEDULER"

#: worker losses a case may cause before it is recorded failed: the scheduler's
#: ``distributed.scheduler.allowed-failures``, set on the embedded LocalCluster; a remote
#: scheduler uses its own (Dask's default is 3; start it with
#: ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=2`` for this limit)
WORKER_LOSSES_ALLOWED = 2

#: how long to wait for a scheduler to answer [s]
CONNECT_TIMEOUT_S = 10.0
#: beyond it, how long the Dask handshake after the connect may take [s]
HANDSHAKE_GRACE_S = 5.0
#: how long ``run --scheduler`` waits for the scheduler's first worker (``--wait-workers``)
#: [s]: a Slurm or PBS job may take minutes to start, and a scheduler with no worker would
#: otherwise wait forever
WAIT_WORKERS_S = 600.0

#: the batch systems of ``run --cluster``: dask-jobqueue's cluster class of each (only Slurm
#: is tested, on a single-node Slurm: tests/test_slurm.py)
JOBQUEUE_CLUSTERS = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster"}
#: the batch systems' names as the messages give them
JOBQUEUE_NAMES = {"slurm": "Slurm", "pbs": "PBS", "sge": "SGE"}
#: the worker jobs' settings unless ``--cluster-option`` gives others: one worker process of
#: one thread per job (Clarabel and numpy are not to be oversubscribed, as on the embedded
#: cluster), 4 GiB (a case takes a few hundred MiB; 4 GiB a core is a common share of a
#: node), and a job name that ``squeue -n`` finds
JOB_DEFAULTS: dict[str, Any] = {
    "cores": 1,
    "processes": 1,
    "memory": "4GiB",
    "job_name": "pipeline-worker",
}
#: the folder under ``--out`` of the jobs' own logs (``<job_name>-<job id>.out/.err``): kept,
#: a failed job's log is the only clue to why it failed
JOB_LOGS_DIR = "cluster-jobs"
#: worker jobs of ``--cluster`` when ``--cluster-jobs`` is not given: a forgotten flag does
#: not flood a shared queue; no more jobs than distinct cases are started anyway
DEFAULT_CLUSTER_JOBS = 2
#: dask-jobqueue's keywords that ``--cluster-option`` does not take: set by the pipeline
#: (``scheduler``, ``name``, ``config_name``), objects that KEY=VALUE cannot give
#: (``security``; ``protocol``: TLS is not supported, tcp is the default), and the
#: deprecated names of others
JOBQUEUE_REFUSED = frozenset(
    {"scheduler", "name", "config_name", "security", "protocol"}
    | {"extra", "job_extra", "env_extra", "header_skip"}
)
#: refused for one batch system only: Slurm's deprecated name of ``account`` (SGE's
#: ``project`` is its ``qsub -P``)
JOBQUEUE_REFUSED_OF = {"slurm": frozenset({"project"})}
#: the types of the keys that are not strings (dask-jobqueue's Job arguments); a value is
#: converted by its key, never by its look (``account=00123`` stays "00123")
JOBQUEUE_INTS = frozenset({"cores", "processes", "job_cpu"})
JOBQUEUE_FLOATS = frozenset({"death_timeout"})
JOBQUEUE_BOOLS = frozenset({"nanny", "shared_temp_directory"})
_TRUE, _FALSE = ("true", "yes", "1", "on"), ("false", "no", "0", "off")
#: how often ``run --cluster`` looks for its first worker [s]
JOBQUEUE_POLL_S = 0.5
#: how long closing a dask-jobqueue cluster (cancelling its jobs) may take [s]
JOBQUEUE_CLOSE_S = 20.0

#: cases in flight per worker thread: enough to keep every worker busy while the client
#: installs a result, few enough that Ctrl-C has little to cancel and claims stay few
IN_FLIGHT_PER_THREAD = 2

#: after Ctrl-C, how long the client waits for the archives of the cases whose workers have
#: their Result (closing an archive takes well under a second), to keep them [s]
INSTALL_TIMEOUT_S = 5.0

#: how often the client looks at its futures while waiting [s]
POLL_S = 0.1

#: tcp://HOST:PORT or HOST:PORT; HOST a name or IPv4 address (no user@, no IPv6 brackets),
#: the port required (Dask's client has no default port and fails only after its timeout)
_ADDRESS = re.compile(r"^(tcp)://[A-Za-z0-9._-]+(:(\d{1,5}))$|^[A-Za-z0-9._-]+:(\d{1,5})$")


def check_address(address: str) -> str:
    """A scheduler address ``tcp://HOST:PORT`` (or ``HOST:PORT``) with a port from 1 to
    65535; raises ValueError naming the value otherwise.  ``tls://`` is refused at once: a
    TLS connection needs a security context (certificates) that ``run`` does not take, and
    without one Dask fails only after its connect timeout."""
    value = address.strip() if isinstance(address, str) else address
    if isinstance(value, str) and value.startswith("tls://"):
        raise ValueError(
            f"scheduler address {address!r}: tls:// is not supported (it needs "
            f"certificates that run does not take); use tcp://HOST:PORT, e.g. "
            f"through an SSH tunnel"
        )
    m = _ADDRESS.match(value) if isinstance(value, str) else None
    if m is None:
        raise ValueError(
            f"scheduler address {address!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"
        )
    port = m.group(3) or m.group(4)
    if port is not None and not 1 <= int(port) <= 65535:
        raise ValueError(
            f"scheduler address {address!r}: port {int(port)} is not allowed; expected 1 to 65535"
        )
    return value


class _SyncCancelBug(logging.Filter):
    """Drops tornado's log record of a known harmless error of distributed's ``sync()``: a
    Ctrl-C while the client waits in it schedules ``cancel()``, which reads ``future`` before
    it is assigned (NameError, distributed/utils.py) and so cancels nothing.  Without this a
    Ctrl-C could print that traceback to the user's terminal."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info
        if not exc or exc[0] is not NameError:
            return True
        tb = exc[2]
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        code = tb.tb_frame.f_code if tb is not None else None
        return not (
            code is not None
            and code.co_name == "cancel"
            and code.co_filename.replace("\\", "/").endswith("distributed/utils.py")
        )


def _quiet_worker_logs():
    """A worker plugin (distributed is imported only when a cluster starts)."""
    from distributed import WorkerPlugin

    class QuietWorkerLogs(WorkerPlugin):
        """On every worker of the embedded cluster, started now or later (after a worker is
        lost): distributed logs errors only.  ``silence_logs`` does not reach a worker
        process's own loggers, and a worker torn down by a Ctrl-C logged "Batched Comm
        Closed" with a traceback at INFO level to the user's terminal."""

        name = "pipeline-quiet-logs"

        def setup(self, worker) -> None:
            logging.getLogger("distributed").setLevel(logging.ERROR)

    return QuietWorkerLogs()


@contextmanager
def _quiet_new_workers():
    """The worker processes started in the block log distributed's errors only from their
    first line: ``DASK_LOGGING__DISTRIBUTED`` in the environment they inherit (dask reads it
    when it is imported there).  The plugin of :func:`_quiet_worker_logs` comes only once the
    cluster is up, and a Ctrl-C while it starts made a worker log "Batched Comm Closed" with
    a traceback at INFO level to the terminal.  The client's own environment is restored."""
    key = "DASK_LOGGING__DISTRIBUTED"
    old = os.environ.get(key)
    os.environ[key] = "error"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


class _ClosedCommNote(logging.Filter):
    """Drops distributed's INFO record "Batched Comm Closed" (with the CommClosedError's
    traceback) in this process: the embedded scheduler logs it when a worker's connection
    closes as a Ctrl-C stops the cluster while it starts, which is expected, not an error."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (
            record.levelno < logging.WARNING and str(record.msg).startswith("Batched Comm Closed")
        )


def _quiet_sync_cancel_bug() -> None:
    """Install :class:`_SyncCancelBug` on tornado's callback logger and
    :class:`_ClosedCommNote` on distributed's batched-comm logger (once each)."""
    for name, cls in (
        ("tornado.application", _SyncCancelBug),
        ("distributed.batched", _ClosedCommNote),
    ):
        log = logging.getLogger(name)
        if not any(isinstance(f, cls) for f in log.filters):
            log.addFilter(cls())


@contextmanager
def _sigint_held():
    """Worker processes started here must not act on Ctrl-C (a terminal sends it to the whole
    process group; only the client acts on it: cancel, then close the cluster), and the
    client must not lose one that comes while they start.  Meanwhile SIGINT is blocked in
    this thread, so that the threads and processes started from it inherit the blocked mask
    (it survives fork and exec) and never receive it, and a Ctrl-C that reaches the client
    is only noted: yields a list that holds the signal number if one came.  The caller
    stops what it started and raises KeyboardInterrupt then (an exception raised in the
    middle of starting a cluster would leave its processes behind).  multiprocessing's
    resource tracker is started first: the thread that starts it unblocks SIGINT afterwards
    (multiprocessing/resource_tracker.py) and would pass that on to the workers it spawns."""
    from multiprocessing import resource_tracker

    seen: list[int] = []
    try:
        resource_tracker.ensure_running()
        old_handler = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    except ValueError:  # not the main thread: nothing to hold
        yield seen
        return
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield seen
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)  # a pending one is noted here
        signal.signal(signal.SIGINT, old_handler)


class NoWorkers(Exception):
    """A ``run --cluster`` whose batch jobs are all gone (walltime, cancelled, failed at
    start): the run stops as after a Ctrl-C (finished cases kept, run.json written), with
    this one line and exit 1."""


class DaskSession:
    """A Dask client with the cluster it started (None for a remote scheduler).  ``lazy``:
    a LocalCluster of that many workers started only when the first case is submitted, so a
    run whose cases are all archived starts no processes."""

    def __init__(
        self,
        client=None,
        cluster=None,
        where: str = "",
        lazy: int | None = None,
        scratch: str | None = None,
        jobqueue: bool = False,
    ):
        self._client, self.cluster, self.where, self.lazy = client, cluster, where, lazy
        #: the embedded cluster's private scratch folder (Dask's lock files and worker
        #: space), removed by :meth:`close`
        self.scratch = scratch
        #: ``cluster`` is a dask-jobqueue cluster: its workers are batch jobs, cancelled by
        #: :meth:`close`, not processes of this one
        self.jobqueue = jobqueue
        #: a dask-jobqueue session's batch system ("slurm"...), its job ids, the folder of
        #: their logs and how long the run waits without a worker [s] (:func:`open_jobqueue`)
        self.kind: str = ""
        self.job_ids: list[str] = []
        self.logs: Path | None = None
        self.wait_workers_s: float = WAIT_WORKERS_S

    def jobs_alive(self) -> bool | None:
        """Whether any job of a dask-jobqueue session is still queued or running (not
        completing): asked of Slurm (``squeue -t``); None when unknown (PBS, SGE, or squeue
        failing)."""
        if self.kind != "slurm" or not self.job_ids:
            return None
        import subprocess

        try:
            r = subprocess.run(
                # queued, running or suspended: a job that is completing (CG, its
                # processes being stopped after a cancel or its walltime) is gone
                [
                    "squeue",
                    "-h",
                    "-o",
                    "%i",
                    "-t",
                    "PD,CF,R,S,RQ,RS,RH,RF,SO",
                    "-j",
                    ",".join(self.job_ids),
                ],
                capture_output=True,
                text=True,
                timeout=30,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        if r.returncode != 0:
            # squeue -j with ids that have all left the queue is an error on some versions
            return False if "Invalid job id" in r.stderr else None
        return bool(set(r.stdout.split()) & set(self.job_ids))

    def check_workers(self, state: dict) -> None:
        """Called while a dask-jobqueue run waits for its cases: raises :class:`NoWorkers`
        when no worker is left and none can come (Slurm lists none of the jobs), or when none
        came back within ``wait_workers_s`` [s]; says once on stderr that it waits.
        ``state`` keeps the time since when no worker is seen (and when it last looked)."""
        now = time.monotonic()
        if now - state.get("looked", 0.0) < JOBQUEUE_POLL_S * 2:
            return
        state["looked"] = now
        if self.client.nthreads():
            state.pop("since", None)
            return
        name = JOBQUEUE_NAMES.get(self.kind, self.kind)
        since = state.setdefault("since", now)
        alive = self.jobs_alive()
        gone = (
            f"its jobs {','.join(self.job_ids)} ended (walltime? cancelled? their logs: "
            f"{self.logs})"
        )
        if alive is False:
            raise NoWorkers(f"no worker of the {name} cluster is left: {gone}")
        if now - since > self.wait_workers_s:
            raise NoWorkers(
                f"no worker of the {name} cluster for {self.wait_workers_s:g} s "
                f"(--wait-workers): {gone}"
            )
        if not state.get("said"):
            state["said"] = True
            import sys

            print(
                f"the {name} cluster has no worker now: waiting up to {self.wait_workers_s:g} s "
                f"(--wait-workers) for one",
                file=sys.stderr,
                flush=True,
            )

    @property
    def client(self):
        if self._client is None:
            started = open_client(self.lazy)
            self._client, self.cluster, self.where = started._client, started.cluster, started.where
            self.scratch = started.scratch
        return self._client

    def threads(self) -> int:
        """Worker threads known to the scheduler now (at least 1); the workers to be started
        of a lazy LocalCluster not yet started."""
        if self._client is None:
            return max(self.lazy or 1, 1)
        try:
            return max(sum(self.client.nthreads().values()), 1)
        except Exception:  # the scheduler is going away
            return 1

    def close(self, fast: bool = False) -> None:
        """Disconnect; stop an embedded cluster (``fast``: after Ctrl-C, not waiting for
        running cases, which are cancelled)."""
        if self._client is None and self.cluster is None:
            if self.scratch:
                import shutil

                shutil.rmtree(self.scratch, ignore_errors=True)
            return
        if self.jobqueue:
            self._close_jobqueue()
            return
        if fast and self.cluster is not None:
            self._kill_local_workers()
        timeout = 2 if fast else 20
        try:
            if self._client is not None:
                self._client.close(timeout=timeout)
        except Exception:
            pass
        if self.cluster is not None:
            try:
                self.cluster.close(timeout=timeout)
            except Exception:
                pass
        if self.scratch:
            import shutil

            shutil.rmtree(self.scratch, ignore_errors=True)

    def _close_jobqueue(self) -> None:
        """Disconnect and cancel every batch job of the dask-jobqueue cluster (also after
        Ctrl-C: its workers run elsewhere, and their cancelled cases stop with the job).
        ``cluster.close`` cancels them (``scancel``); the ids known beforehand are cancelled
        once more afterwards in case it did not finish in its time (a job already gone is
        not an error)."""
        import subprocess

        # ids only: a Job object still referenced when the cluster closes fails its check
        # that every job it created is closed (dask-jobqueue's Job.close leaves its status),
        # and the process then waited 10 s at exit for distributed to close it again
        workers = getattr(self.cluster, "workers", {})
        ids = [str(j.job_id) for j in workers.values() if getattr(j, "job_id", None)]
        cancel = getattr(getattr(self.cluster, "job_cls", None), "cancel_command", None)
        try:
            if self._client is not None:
                self._client.close(timeout=JOBQUEUE_CLOSE_S)
        except Exception:
            pass
        try:
            if self.cluster is not None:
                self.cluster.close(timeout=JOBQUEUE_CLOSE_S)
        except Exception:
            pass
        if ids and cancel:
            try:
                subprocess.run(
                    [*cancel.split(), *ids],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    timeout=JOBQUEUE_CLOSE_S,
                    check=False,
                )
            except (OSError, subprocess.TimeoutExpired):
                pass

    def _kill_local_workers(self) -> None:
        """SIGKILL the worker processes of the embedded cluster, which this process started
        (their nannies run here and are told not to restart them): their cases are cancelled,
        and a running SCA step does not stop for a cancel.  The temporary case folders they
        leave are in the system's temporary directory, never under ``--out``."""
        import psutil
        from distributed.core import Status

        for nanny in getattr(self.cluster, "workers", {}).values():
            nanny.status = Status.closing_gracefully  # it closes, not restarts, when killed
        try:
            procs = [
                p
                for p in psutil.Process().children(recursive=True)
                if "spawn_main" in " ".join(p.cmdline())
            ]  # not the resource tracker
        except psutil.Error:
            return
        for p in procs:
            try:
                p.kill()
            except psutil.Error:
                pass
        psutil.wait_procs(procs, timeout=1.0)


def open_client(
    jobs: int, scheduler: str | None = None, wait_workers_s: float = WAIT_WORKERS_S
) -> DaskSession:
    """Connect to ``scheduler``, else start an embedded LocalCluster of ``jobs`` worker
    processes with one thread each.  Raises OSError naming the address when a scheduler does
    not answer within :data:`CONNECT_TIMEOUT_S` (+ :data:`HANDSHAKE_GRACE_S`), or has no
    worker after ``wait_workers_s`` [s] (saying on stderr that it waits, when it has none)."""
    _quiet_sync_cancel_bug()
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        # Client's timeout covers the TCP connect, not the handshake: a listener that is not
        # a Dask scheduler (an HTTP server, say) accepted and then hung forever.  The whole
        # connection is bounded here, in a daemon thread.
        import threading

        got: dict = {}

        def connect():
            try:
                got["client"] = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except BaseException as e:  # noqa: BLE001 - handed to the caller below
                got["error"] = e

        t = threading.Thread(target=connect, daemon=True, name="pipeline-dask-connect")
        t.start()
        t.join(CONNECT_TIMEOUT_S + HANDSHAKE_GRACE_S)
        if t.is_alive():
            raise OSError(
                f"cannot connect to the Dask scheduler {scheduler}: no Dask "
                f"handshake within {CONNECT_TIMEOUT_S + HANDSHAKE_GRACE_S:g} s "
                f"(is a Dask scheduler listening there?)"
            )
        e = got.get("error")
        if isinstance(e, (OSError, TimeoutError)):
            raise OSError(
                f"cannot connect to the Dask scheduler {scheduler} within "
                f"{CONNECT_TIMEOUT_S:g} s ({type(e).__name__}: {e})"
            ) from None
        if e is not None:
            raise e
        client = got["client"]
        if not client.nthreads():
            import sys

            print(
                f"the Dask scheduler {scheduler} has no worker yet: waiting up to "
                f"{wait_workers_s:g} s (--wait-workers)",
                file=sys.stderr,
                flush=True,
            )
            try:
                client.wait_for_workers(1, timeout=wait_workers_s)
            except (TimeoutError, OSError):
                client.close(timeout=2)
                raise OSError(
                    f"the Dask scheduler {scheduler} has no worker after "
                    f"{wait_workers_s:g} s (--wait-workers); start workers with "
                    f"'dask worker {scheduler}'"
                ) from None
        return DaskSession(client, None, f"scheduler {scheduler}")
    import tempfile

    # Dask's scratch space (its global and purge lock files, the workers' folders) goes to a
    # private temporary folder that close() removes, not to $TMPDIR/dask-scratch-space,
    # which it would leave behind
    scratch = tempfile.mkdtemp(prefix="pipeline-dask-")
    session = DaskSession(None, None, f"{jobs} local workers", scratch=scratch)
    try:
        with (
            dask.config.set(
                {
                    "distributed.scheduler.allowed-failures": WORKER_LOSSES_ALLOWED,
                    "temporary-directory": scratch,
                }
            ),
            _sigint_held() as seen,
            _quiet_new_workers(),
        ):
            # dashboard on a free port (it needs bokeh, which is not installed: nothing is
            # served); the workers' own temporary folders (a case's, which a killed worker
            # leaves) go there too (TMPDIR of the worker processes), so close() removes them
            session.cluster = LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
                local_directory=scratch,
                env={"TMPDIR": scratch},
            )
            session._client = Client(session.cluster, set_as_default=False)
            session._client.register_plugin(_quiet_worker_logs())
        if seen:  # Ctrl-C while the cluster started: stop it, then act on the Ctrl-C
            raise KeyboardInterrupt
    except BaseException:
        with _sigint_held():  # a second Ctrl-C waits until the cluster is stopped
            session.close(fast=True)
        raise
    return session


# ---------------------------------------------------------------------------- batch jobs


@dataclasses.dataclass(frozen=True)
class JobQueueSpec:
    """``run --cluster KIND --cluster-jobs JOBS --cluster-option ...``: the batch system
    (a key of :data:`JOBQUEUE_CLUSTERS`), the worker jobs to start, and dask-jobqueue's
    keyword arguments of each job (checked by :func:`jobqueue_options`, without
    :data:`JOB_DEFAULTS`, which :func:`open_jobqueue` adds)."""

    kind: str
    jobs: int
    options: dict


def _jobqueue(kind: str):
    """dask-jobqueue's cluster class of ``kind``; ImportError naming the install when
    dask-jobqueue is missing."""
    # importing dask_jobqueue (its runner module) replaces the SIGINT handler with one that
    # calls sys.exit(): a Ctrl-C would end the run with exit 0, not cancel it (exit 130);
    # the handler in place before is put back
    try:
        before = signal.getsignal(signal.SIGINT)
    except ValueError:  # pragma: no cover - no signals here
        before = None
    try:
        import dask_jobqueue
    except ImportError:
        raise ImportError(
            f"--cluster {kind} needs dask-jobqueue: pip install 'pipeline[cluster]' "
            f"(or pip install dask-jobqueue)"
        ) from None
    finally:
        if before is not None and signal.getsignal(signal.SIGINT) is not before:
            try:
                signal.signal(signal.SIGINT, before)
            except ValueError:  # not the main thread: it cannot have been replaced
                pass
    return getattr(dask_jobqueue, JOBQUEUE_CLUSTERS[kind])


def jobqueue_keys(kind: str) -> dict[str, Any]:
    """The keys ``--cluster-option`` takes for ``kind``, each with its default from
    dask-jobqueue's configuration (``jobqueue.<kind>.<key>``; a list there makes the key
    list-valued): the keyword parameters of the Job class (``SLURMJob``...) and of its base
    ``Job``, read from their signatures, less :data:`JOBQUEUE_REFUSED` (and those of
    :data:`JOBQUEUE_REFUSED_OF` for ``kind``)."""
    import inspect

    import dask

    cls = _jobqueue(kind)  # first: it imports dask_jobqueue
    from dask_jobqueue.core import Job

    names: set[str] = set()
    for f in (cls.job_cls.__init__, Job.__init__):
        for i, p in enumerate(inspect.signature(f).parameters.values()):
            if i and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):  # not self
                names.add(p.name)
    config = cls.job_cls.config_name
    refused = JOBQUEUE_REFUSED | JOBQUEUE_REFUSED_OF.get(kind, frozenset())
    return {
        n: dask.config.get(f"jobqueue.{config}.{n.replace('_', '-')}", None)
        for n in sorted(names - refused)
    }


def _typed(key: str, text: str, default: Any) -> Any:
    """A ``--cluster-option`` value converted by its key: an integer >= 1 (``cores``,
    ``processes``), a number > 0 (``death_timeout``), a bool (``nanny``...: true/false,
    yes/no, 1/0, on/off), a number where dask-jobqueue's configuration has one, else the
    text as given.  ValueError naming the pair."""
    pair = f"--cluster-option {key}={text}"
    if key in JOBQUEUE_INTS:
        if not re.fullmatch(r"\+?\d+", text) or int(text) < 1:
            raise ValueError(f"{pair}: expected an integer >= 1")
        return int(text)
    if key in JOBQUEUE_BOOLS or isinstance(default, bool):
        if text.lower() not in _TRUE + _FALSE:
            raise ValueError(f"{pair}: expected true or false")
        return text.lower() in _TRUE
    if key in JOBQUEUE_FLOATS or isinstance(default, (int, float)):
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not (v > 0 and v < float("inf")):
            raise ValueError(f"{pair}: expected a number > 0")
        return int(v) if isinstance(default, int) and v == int(v) else v
    return text


def jobqueue_options(kind: str, pairs: list[str]) -> dict[str, Any]:
    """``--cluster-option KEY=VALUE`` (repeatable) as dask-jobqueue keyword arguments for
    ``kind``; a list-valued key (``job_extra_directives``...) repeated builds a list.  Raises
    ImportError without dask-jobqueue, ValueError naming the bad pair otherwise: no ``=``,
    a key the Job class does not take (listing those it takes), a scalar key given twice, a
    value the Job class refuses (it is built once here, writing nothing: a bad ``memory``,
    say), or an ``interface`` this machine does not have."""
    keys = jobqueue_keys(kind)
    got: dict[str, Any] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"--cluster-option {pair!r}: expected KEY=VALUE, e.g. memory=4GiB")
        if key not in keys:
            raise ValueError(
                f"--cluster-option {pair!r}: {key!r} is not a keyword of dask-jobqueue's "
                f"{JOBQUEUE_CLUSTERS[kind]} jobs; expected one of {', '.join(keys)}"
            )
        if isinstance(keys[key], list):
            got.setdefault(key, []).append(value)
        elif key in got:
            raise ValueError(
                f"--cluster-option {pair!r}: {key} is given twice (it takes one value)"
            )
        else:
            got[key] = _typed(key, value, keys[key])
    if "memory" in got:
        from dask.utils import parse_bytes

        try:
            ok = parse_bytes(str(got["memory"])) > 0
        except (ValueError, TypeError):
            ok = False
        if not ok:
            raise ValueError(
                f"--cluster-option memory={got['memory']}: expected a positive size, e.g. 4GiB"
            )
    if "interface" in got:
        import psutil

        have = sorted(psutil.net_if_addrs())
        if got["interface"] not in have:
            raise ValueError(
                f"--cluster-option interface={got['interface']}: no such network interface "
                f"here; expected one of {', '.join(have)}"
            )
    job_kw = {**JOB_DEFAULTS, **got}
    job_kw.pop("log_directory", None)  # the check must not create it
    cls = _jobqueue(kind)
    try:
        job = cls.job_cls("tcp://127.0.0.1:8786", name="pipeline-check", **job_kw)
        job.job_script()
    except Exception as e:  # whatever dask-jobqueue raises for a value it cannot use
        raise ValueError(
            f"--cluster-option: dask-jobqueue's {JOBQUEUE_CLUSTERS[kind]} refuses "
            f"{', '.join(pairs) or 'the defaults'}: {' '.join(str(e).split())}"
        ) from None
    return got


def _sbatch_error(e: BaseException) -> str:
    """The last line of a failed submission's stderr (dask-jobqueue's RuntimeError quotes
    the command, its stdout and stderr), else the error."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[-1] if lines else type(e).__name__


def open_jobqueue(spec: JobQueueSpec, out: Path, wait_workers_s: float) -> DaskSession:
    """Start a dask-jobqueue cluster of ``spec`` (its scheduler in this process, with
    :data:`WORKER_LOSSES_ALLOWED`), submit ``spec.jobs`` worker jobs of
    :data:`JOB_DEFAULTS` overridden by ``spec.options``, and wait up to ``wait_workers_s``
    [s] for the first worker (saying on stderr that it waits).  The jobs' logs go to
    ``<out>/cluster-jobs/``; each job works in its node's temporary directory
    (``$TMPDIR`` or /tmp: its current folder and the worker's ``local_directory``), so
    nothing is written in this process's current folder.  Raises OSError (the jobs
    cancelled) when the batch system refuses a job or no worker comes in time; on Ctrl-C
    (KeyboardInterrupt) the jobs are cancelled too."""
    import shutil

    import dask
    from distributed import Client

    name = JOBQUEUE_NAMES[spec.kind]
    cls = _jobqueue(spec.kind)
    submit = cls.job_cls.submit_command
    if shutil.which(submit) is None:
        raise OSError(f"--cluster {spec.kind}: {submit} is not on PATH (is this a {name} host?)")
    opts = {**JOB_DEFAULTS, **spec.options}
    # a relative log_directory is under --out, like the default (nothing in the current folder)
    opts["log_directory"] = str((out / opts.get("log_directory", JOB_LOGS_DIR)).absolute())
    logs = Path(opts["log_directory"])
    opts.setdefault("local_directory", "${TMPDIR:-/tmp}")
    # the job's current folder: the node's temporary directory, not the one sbatch was run
    # from (this process's, which gets nothing)
    opts["job_script_prologue"] = ['cd "${TMPDIR:-/tmp}"', *opts.get("job_script_prologue", [])]
    session = DaskSession(None, None, "", jobqueue=True)
    try:
        with (
            dask.config.set({"distributed.scheduler.allowed-failures": WORKER_LOSSES_ALLOWED}),
            _sigint_held() as seen,
        ):
            # the cluster's event loop thread and the sbatch/scancel it runs inherit the
            # blocked SIGINT: a Ctrl-C in the terminal cannot interrupt a scancel
            session.cluster = cluster = cls(
                scheduler_options={"dashboard_address": ":0"}, silence_logs="error", **opts
            )
            session._client = Client(cluster, set_as_default=False)

            async def submit_jobs() -> None:
                # what cluster.scale(jobs=...) does, but awaited here, so that a refused
                # submission raises to us (scale leaves it to a callback that only logs it)
                while len(cluster.worker_spec) < spec.jobs:
                    cluster.worker_spec.update(cluster.new_worker_spec())
                await cluster._correct_state()

            try:
                cluster.sync(submit_jobs)
            except Exception as e:
                raise OSError(
                    f"{name} refused a worker job ({submit}): {_sbatch_error(e)}"
                ) from None
        if seen:
            raise KeyboardInterrupt
        ids = sorted((str(j.job_id) for j in cluster.workers.values()), key=lambda i: (len(i), i))
        session.kind, session.job_ids, session.logs = spec.kind, ids, logs
        session.wait_workers_s = wait_workers_s
        session.where = (
            f"{name} cluster {cluster.scheduler_address}, {spec.jobs} jobs "
            f"{opts['job_name']} {','.join(ids)}, logs in {logs}"
        )
        if not session._client.nthreads():
            import sys

            print(
                f"the {name} cluster has no worker yet: waiting up to {wait_workers_s:g} s "
                f"(--wait-workers) for its jobs {','.join(ids)}",
                file=sys.stderr,
                flush=True,
            )
            # polled in short sleeps, which a Ctrl-C interrupts at once
            deadline = time.monotonic() + wait_workers_s
            while not session._client.nthreads() and time.monotonic() < deadline:
                time.sleep(JOBQUEUE_POLL_S)
                if not session._client.nthreads() and session.jobs_alive() is False:
                    raise OSError(
                        f"the {name} jobs {','.join(ids)} ended before a worker started; "
                        f"their logs are in {logs}"
                    )
            if not session._client.nthreads():
                raise OSError(
                    f"no worker of the {name} cluster after {wait_workers_s:g} s "
                    f"(--wait-workers); its jobs {','.join(ids)} were cancelled; their logs "
                    f"are in {logs}"
                ) from None
    except BaseException:
        with _sigint_held():  # a second Ctrl-C waits until the jobs are cancelled
            session.close(fast=True)
        raise
    return session


# ---------------------------------------------------------------------------- on a worker


def compute_on_worker(
    case: Case, stage: Stage, rerun: str, rerun_url: str | None, topic: str, fingerprint: str
) -> dict:
    """Run on a Dask worker: compute ``case`` in a private temporary folder and return
    ``{"outcome": <Outcome fields>, "archive": <the archive's bytes or None>, "worker":
    <address>}``.  ``stage`` is the client's stage function (the registry's dispatcher,
    :func:`pipeline.solvers.stage`, pickled by reference, or a test's fake stage), passed to
    :func:`pipeline.run.runner.run_case`.  ``rerun``: ``spawn`` and
    ``connect`` stream from here to ``rerun_url``; other modes log nothing here (``save`` is
    rebuilt by the client).  Progress events go to the scheduler's ``topic``."""
    import shutil
    import tempfile

    from pipeline.run.progress import ProgressObserver

    try:
        from distributed import get_worker

        worker = get_worker()
        where = worker.address

        def send(ev):
            worker.log_event(topic, list(ev))
    except (ImportError, ValueError):  # called outside a worker (tests of this function)
        where = ""

        def send(ev):
            return None

    live = None
    if rerun in ("spawn", "connect"):
        from pipeline.run.live import LiveSession

        live = LiveSession(rerun, rerun_url)
    tmp = Path(tempfile.mkdtemp(prefix="pipeline-case-"))
    try:
        o = run_case(
            case,
            tmp,
            force=True,
            live=live,
            progress=ProgressObserver(case.case_id, send),
            stage=stage,
            fingerprint=fingerprint,
        )
        path = case.path(tmp)
        data = path.read_bytes() if path.is_file() else None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"outcome": dataclasses.asdict(o), "archive": data, "worker": where}


# ---------------------------------------------------------------------------- the client


def _install(
    case: Case, got: dict, out: Path, save_rrd: bool, attempts: int, fingerprint: str
) -> Outcome:
    """What a worker sent for ``case``, checked and written under ``out``: the archive is
    verified as the file it will be (bytes, digest, identity, and made by the code running
    here), written atomically, and the outcome judged from it; a case that failed on the
    worker has no archive and keeps the worker's ``failed`` outcome.  ``fingerprint``: the code
    fingerprint the run's stage gives (:func:`pipeline.store.provenance.stage_fingerprint`)."""
    t0 = time.perf_counter()
    path = case.path(out)
    sent = Outcome(**got["outcome"])
    times: dict[str, Any] = dict(
        wall_time_s=sent.wall_time_s,
        cpu_time_s=sent.cpu_time_s,
        attempts=max(attempts, 1),
        worker=str(got.get("worker", "")),
    )
    data = got.get("archive")
    if data is None:
        return dataclasses.replace(sent, archive=str(path), **times)
    base = case_base(case, path)
    try:
        meta, res = _archive.read_verified(path, data=data)
    except _archive.ArchiveError as e:
        return Outcome.judged(
            base,
            _outcomes.failure(
                f"the archive sent by worker {times['worker']} failed verification: {e}"
            ),
            **times,
        )
    if meta["provenance"].get("code_fingerprint") != fingerprint:
        return Outcome.judged(
            base,
            _outcomes.failure(
                f"worker {times['worker']} runs other pipeline code (code fingerprint "
                f"{meta['provenance'].get('code_fingerprint')}, here "
                f"{fingerprint}); install the same pipeline code and numpy, "
                f"scipy, cvxpy and clarabel versions on every worker"
            ),
            **times,
        )
    safeio.atomic_write_bytes(path, data, root=out)
    for stale in (
        _archive.partial_path(path),  # of an interrupted earlier run (we hold the claim)
        Path(str(path.with_suffix(".rrd")) + _archive.PARTIAL_SUFFIX),
    ):
        try:
            safeio.clear_name(stale)
        except OSError:
            pass
    client_s = time.perf_counter() - t0
    if save_rrd:
        try:
            from pipeline.run.live import rebuild_rrd

            rebuild_rrd(path, out)
        except Exception as e:  # a view: one warning, the archive is the record
            warnings.warn(
                f"{path.with_suffix('.rrd')}: not rebuilt ({type(e).__name__}: {e})",
                RuntimeWarning,
                stacklevel=2,
            )
    summary = Outcome.archived(case, Found(path, res, _outcomes.COMPUTED))
    return dataclasses.replace(summary, client_time_s=client_s, **times)


def _lost(case: Case, out: Path, e: BaseException, attempts: int) -> Outcome:
    base = case_base(case, case.path(out))
    from distributed import KilledWorker

    if isinstance(e, KilledWorker):
        died = int(getattr(e, "allowed_failures", WORKER_LOSSES_ALLOWED)) + 1
        why = (
            f"its worker died {died} times while computing it (a crash or out of memory); "
            f"not retried further"
        )
        attempts = died
    else:
        why = f"worker error: {type(e).__name__}: {e}"
    return Outcome.judged(base, _outcomes.failure(why), attempts=attempts)


def _losses(dask_scheduler, key: str) -> int:
    """Run on the scheduler: how many workers died while computing task ``key``."""
    ts = dask_scheduler.tasks.get(key)
    return 0 if ts is None else int(ts.suspicious)


def _attempts(session: DaskSession, fut, started: int) -> int:
    """Times a case was started on a worker: the ``start`` events that reached us, or one
    more than the workers lost while computing it (a worker killed at once may never have
    sent its event)."""
    try:
        lost = session.client.run_on_scheduler(_losses, key=fut.key)
    except Exception:  # an old or locked-down scheduler: the events alone
        lost = 0
    return max(started, lost + 1)


def run_on_dask(
    work: list,
    out: Path,
    force: bool,
    session: DaskSession,
    live,
    bar,
    finished,
    cost,
    stage: Stage | None = None,
    advance=None,
) -> None:
    """Compute the work items of a sweep (``sweep._Work``, longest first) on ``session``;
    ``finished(work, outcome)`` is called for each as it ends (with the case's archiving,
    under the deferral of Ctrl-C), then ``advance(work)``, outside it: the work items it
    returns (the next steps of reliability searches, if any) are queued too; after a
    Ctrl-C, only ``finished``.  ``live``: the run's
    :class:`pipeline.run.live.LiveSession` or None; ``cost(case)``: its estimated time [s]
    (the scheduler's priority).  KeyboardInterrupt archives the cases whose workers have
    finished, cancels every other future, releases the claims and propagates.  ``stage``: the
    function that computes a case, sent to the workers with each case (None: the registry's,
    :func:`pipeline.run.runner.default_stage`, pickled by reference)."""
    stage = stage if stage is not None else default_stage()

    mode, url = ("off", None) if live is None else (live.mode, live.url)
    if mode == "serve":
        live._start_server()
        mode, url = "connect", f"rerun+http://127.0.0.1:{live.grpc_port}/proxy"
    topic = f"pipeline-progress-{secrets.token_hex(6)}"
    starts: Counter = Counter()

    resulted: set = set()  # case ids whose worker has sent the Result (writing its archive)

    def on_event(event) -> None:
        msg = tuple(event[1])
        if msg and msg[0] == "start":
            starts[msg[1]] += 1
        elif msg and msg[0] == "result":
            resulted.add(msg[1])
        bar.event(msg)

    subscribed: list = []
    queue, waiting = deque(work), []  # waiting: cases another run holds
    # the fingerprint is the client's, computed once: the workers' archives must carry it
    store = CaseStore(out, fingerprint=stage_fingerprint(stage))

    inflight: dict = {}  # future -> (work item, claim)

    def _finished(w, o) -> None:
        finished(w, o)
        if advance is not None:
            queue.extend(advance(w))

    def submit(w, claim) -> None:
        c = w.case
        client = session.client  # an embedded cluster starts with the first case to compute
        if not subscribed:
            client.subscribe_topic(topic, on_event)
            subscribed.append(topic)
        fut = client.submit(
            compute_on_worker,
            c,
            stage,
            mode,
            url,
            topic,
            store.fingerprint,
            key=f"{c.technique}-{c.case_id}-{secrets.token_hex(4)}",
            priority=int(cost(c)),
            pure=False,
        )
        inflight[fut] = (w, claim)

    def admit(w, block: bool) -> None:
        try:
            got = store.obtain(w.case, force, wait=block)
        except OSError as e:  # e.g. its archive cannot be linked here: this case only
            _finished(w, Outcome.crashed(w.case, out, e))
            return
        if isinstance(got, Busy):
            waiting.append((w, got.message))
        elif isinstance(got, Found):
            _finished(w, Outcome.archived(w.case, got))
        else:
            submit(w, got)

    def _take(fut) -> tuple:
        """Archive the case of the finished future ``fut``; returns (its work item, its
        outcome)."""
        w, claim = inflight.pop(fut)
        c = w.case
        try:
            tries = _attempts(session, fut, starts[c.case_id])
            try:
                got = fut.result()
            except Exception as e:  # KilledWorker, or an error outside run_case
                o = _lost(c, out, e, tries)
            else:
                try:
                    o = _install(
                        c,
                        got,
                        out,
                        mode == "save",
                        tries,
                        archive_fingerprint(c, store.fingerprint),
                    )
                except OSError as e:  # its archive cannot be written here: this case only
                    o = Outcome.crashed(c, out, e)
        finally:
            claim.release()
        fut.release()
        return w, o

    watch: dict = {}  # DaskSession.check_workers's state
    try:
        window = IN_FLIGHT_PER_THREAD * session.threads()
        while queue or inflight or waiting:
            while queue and len(inflight) < window:
                admit(queue.popleft(), block=False)
            if not queue and not inflight and waiting:
                w, _msg = waiting.pop(0)
                admit(w, block=True)  # wait for the other run, then reuse (or compute)
                continue
            if not inflight:
                continue
            done = [f for f in inflight if f.done()]
            if not done:
                time.sleep(POLL_S)
                if session.jobqueue:
                    session.check_workers(watch)
            for fut in done:
                with sigint_deferred():  # a case being archived is archived, then Ctrl-C acts
                    w, o = _take(fut)
                    finished(w, o)
                if advance is not None:  # may verify a search's step: interruptible
                    queue.extend(advance(w))
            if done:
                window = IN_FLIGHT_PER_THREAD * session.threads()
    except (KeyboardInterrupt, NoWorkers):
        # a case whose worker has its Result is installed, not cancelled: a Ctrl-C loses no
        # finished case (the worker, still alive here, closes the archive and returns it)
        ending = [
            f
            for f, (w, _) in inflight.items()
            if f.status == "finished" or w.case.case_id in resulted
        ]
        if ending:
            from distributed import wait

            try:
                wait(ending, timeout=INSTALL_TIMEOUT_S)
            except Exception:  # a timeout: those not finished are computed by the next run
                pass
        for fut in [f for f in ending if f.status == "finished"]:
            w, claim = inflight.pop(fut)
            try:
                o = _install(
                    w.case,
                    fut.result(timeout=INSTALL_TIMEOUT_S),
                    out,
                    mode == "save",
                    max(starts[w.case.case_id], 1),
                    archive_fingerprint(w.case, store.fingerprint),
                )
            except Exception:  # not readable in time: it is computed by the next run
                inflight[fut] = (w, claim)
                continue
            claim.release()
            finished(w, o)  # recorded; no search goes on
        futs = list(inflight)
        try:
            if futs:
                session.client.cancel(futs, force=True)
        except Exception:
            pass
        for _w, claim in inflight.values():
            claim.release()
        raise
    finally:
        if subscribed:
            try:
                session.client.unsubscribe_topic(topic)
            except Exception:
                pass


def scheduler_address(flag: str | None) -> str | None:
    """``--scheduler`` if given, else ``$PIPELINE_SCHEDULER`` (empty: none), checked."""
    value = flag if flag is not None else os.environ.get(SCHEDULER_ENV) or None
    return None if value is None else check_address(value)
