"""Command line: ``python -m pipeline {run,list,report,replay,diff,bench,export,verify} ...``.

Imports are lazy so that ``--help`` and configuration errors are fast.  Every user-input
error (a :class:`pipeline.study.schema.ConfigError`, a bad argument) prints exactly one line
``error: <message>`` on stderr and exits 2, before anything is written under ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import stat
import sys
from pathlib import Path

from pipeline.run import RERUN_SINKS
from pipeline.study.schema import VERIFY_MODELS

EXIT_USAGE = 2
EXIT_ENVIRONMENT = 1


class UsageError(Exception):
    """A user-input error found by the CLI itself (exit 2, one line)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block), like every other input error."""

    def error(self, message):  # noqa: D102 - argparse API
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _path(s: str) -> Path:
    """argparse type of a path argument: not empty (``Path('')`` would be the current folder)."""
    if not s:
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return Path(s)


#: most digits of an integer argument (--seed): SeedSequence takes any integer, but one of
#: thousands of digits is a typo, and argparse would echo it whole
INT_ARG_DIGITS_MAX = 100


def _int_arg(s: str) -> int:
    """argparse type of an integer argument, with a bad value shown shortened."""
    t = s.strip()
    digits = t.lstrip("+-")
    if not digits.isdigit():
        shown = t if len(t) <= 40 else f"{t[:20]}...({len(t)} characters)"
        raise argparse.ArgumentTypeError(f"expected an integer, got {shown!r}")
    if len(digits) > INT_ARG_DIGITS_MAX:
        raise argparse.ArgumentTypeError(
            f"an integer of {len(digits):,} digits "
            f"({digits[:3]}...); expected at most "
            f"{INT_ARG_DIGITS_MAX} digits"
        )
    return int(t)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m pipeline",
        description="Reproducible study pipeline for Cho & Choi, "
        "'IRS-Aided Energy Efficient UAV Communication'.",
    )
    sub = p.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser(
        "run",
        help="run a study (a bundled study's name, see list, or a path "
        "to a .toml), 'paper' or 'all', then draw its figures",
    )
    r.add_argument(
        "study",
        metavar="STUDY",
        help="study name (pipeline/studies/NAME.toml), "
        "path, 'paper' (the studies of Figs. 1-7) or "
        "'all' (every bundled study: hours); each case "
        "once",
    )
    r.add_argument(
        "--out", type=_path, default=Path("artifacts"), help="artifact root (default: artifacts/)"
    )
    r.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a study key with a TOML value, e.g. scenario.P_c=0.05 or "
        "'sweep.Q_mbit=[20, 100]' (repeatable)",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="recompute cases already in the cache (and redraw the figures)",
    )
    r.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="cases in parallel on an embedded Dask LocalCluster of N worker "
        "processes, one thread each (default: the number of cores); --jobs 1 "
        "computes one case after another in this process (for debugging)",
    )
    r.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the cases on a running Dask scheduler, e.g. tcp://host:8786 "
        "(default: $PIPELINE_SCHEDULER; none: the embedded cluster); workers "
        "need no shared file system, archives are written here",
    )
    r.add_argument(
        "--cluster",
        choices=("slurm", "pbs", "sge"),
        default=None,
        help="run the cases on batch jobs started here through dask-jobqueue "
        "(pip install 'pipeline[cluster]'): one worker of one thread per job, "
        "cancelled at the end and on Ctrl-C; job logs in <out>/cluster-jobs/ "
        "(slurm is tested on a single node; pbs and sge are not)",
    )
    r.add_argument(
        "--cluster-jobs",
        type=int,
        default=None,
        metavar="N",
        help="with --cluster: worker jobs to submit (default 2; never more than distinct cases)",
    )
    r.add_argument(
        "--cluster-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --cluster: a keyword of dask-jobqueue's job, e.g. memory=4GiB, "
        "walltime=04:00:00, queue=NAME, account=NAME, interface=ib0 (repeatable; "
        "a list-valued key such as job_extra_directives=--exclusive repeated "
        "builds a list; defaults cores=1 processes=1 memory=4GiB "
        "job_name=pipeline-worker)",
    )
    r.add_argument(
        "--wait-workers",
        type=float,
        default=None,
        metavar="SECONDS",
        help="with --scheduler or --cluster: how long to wait for the first worker "
        "before giving up with exit 1 (default 600; a cluster job may take minutes "
        "to start)",
    )
    r.add_argument(
        "--rerun",
        choices=RERUN_SINKS,
        default="save",
        help="live view of the SCA iterates: save an .rrd beside each archive "
        "(default), spawn a viewer, connect to --rerun-url, serve a web "
        "viewer, or off",
    )
    r.add_argument(
        "--rerun-url", default=None, metavar="URL", help="viewer address for --rerun connect"
    )

    sub.add_parser("list", help="list the studies and what is archived").add_argument(
        "--out", type=_path, default=Path("artifacts"), help="artifact root (default: artifacts/)"
    )

    rep = sub.add_parser("report", help="draw the figures and tables from the archives")
    rep.add_argument(
        "--out", type=_path, default=Path("artifacts"), help="artifact root (default: artifacts/)"
    )
    rep.add_argument(
        "--allow-missing",
        action="store_true",
        help="skip figures whose archives are missing instead of failing",
    )

    rp = sub.add_parser(
        "replay",
        help="replay an MCAP archive into Rerun: a case's SCA iterates and flight, or a "
        "verification's delivered data",
    )
    rp.add_argument(
        "archive",
        type=Path,
        metavar="ARCHIVE",
        help="a case's archive (<out>/<study>/NAME.mcap) or a verification archive "
        "(<out>/<study>/verify/NAME.mcap)",
    )
    g = rp.add_mutually_exclusive_group()
    g.add_argument("--save", type=_path, default=None, metavar="OUT.rrd", help="write an .rrd file")
    g.add_argument("--spawn", action="store_true", help="open a Rerun viewer")

    d = sub.add_parser(
        "diff", help="compare two archives, two study folders or two artifact roots, case by case"
    )
    d.add_argument(
        "a",
        type=Path,
        metavar="A",
        help="an archive (.mcap), a study folder "
        "(<out>/<study>) or an artifact root (an --out folder)",
    )
    d.add_argument("b", type=Path, metavar="B", help="the same kind of input as A")
    d.add_argument(
        "--profile",
        choices=("physical", "exact"),
        default=None,
        help="tolerance profile: physical (default; what an interior-point solution "
        "determines, holds across machines) or exact (bit identity)",
    )
    d.add_argument(
        "--rtol",
        type=float,
        default=None,
        metavar="R",
        help="custom relative tolerance for every number (instead of a profile)",
    )
    d.add_argument(
        "--atol",
        type=float,
        default=None,
        metavar="M",
        help="custom absolute tolerance for every number (instead of a profile)",
    )

    b = sub.add_parser(
        "bench",
        help="time the solver on a reference case, or (--studies) "
        "'run paper' + 'report' from an empty and a full cache",
    )
    b.add_argument("--json", dest="as_json", action="store_true", help="machine-readable output")
    mode = b.add_mutually_exclusive_group()  # one benchmark per call; none: the solver's
    mode.add_argument(
        "--studies",
        action="store_true",
        help="time 'run paper' then 'report' in a fresh artifact root, twice (empty "
        "cache, full cache); takes minutes",
    )
    mode.add_argument(
        "--sweep",
        metavar="STUDY",
        nargs="?",
        const="fig7",
        default=None,
        help="every case of STUDY (default: fig7) in this process, one after the "
        "other: SCA and IPM iterations, recoveries, CPU time, energy, outcome "
        "per case and in total (with --set, e.g. solver.acceleration=none)",
    )
    mode.add_argument(
        "--initial",
        action="store_true",
        help="every SCA case of fig7 from both starts, solver.initial = paper and "
        "low_complexity: iterations, wall time, energy; takes many minutes",
    )
    mode.add_argument(
        "--compile",
        action="store_true",
        help="the cvxpy backend's compile and per-iteration times with and without DPP "
        "(default scenario, Q = 100 Mbit): the measurement behind solver USE_DPP",
    )
    b.add_argument(
        "--out",
        type=_path,
        default=None,
        metavar="DIR",
        help="artifact root for --studies (default: a new temporary directory; must not exist)",
    )
    b.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="--jobs of 'run paper' (default: the number of cores)",
    )
    mode.add_argument(
        "--verifier",
        action="store_true",
        help="time only the delivery verifier of 'verify' (N = 328, K = 3, W = 4, "
        "F = 1000; seconds)",
    )
    mode.add_argument(
        "--executor",
        metavar="STUDY",
        nargs="?",
        const="deployments",
        default=None,
        help="time STUDY (default: deployments) from an empty cache with 1 (in "
        "process) and 2 local Dask workers: cases per minute, scaling "
        "efficiency, client overhead per case, projected time of 1,000 "
        "deployments on 64 workers",
    )
    b.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --executor or --sweep: override a study key, e.g. deployments.count=2",
    )

    e = sub.add_parser(
        "export",
        help="write a study's results, iterates, trajectories and layouts as tables "
        "(<out>/<study>/export/)",
    )
    e.add_argument("study", metavar="STUDY", help="study name or path to a .toml (an SCA study)")
    e.add_argument(
        "--format",
        dest="fmt",
        choices=("csv", "parquet"),
        default="csv",
        help="table format (default: csv; parquet needs pyarrow)",
    )
    e.add_argument(
        "--out",
        type=_path,
        default=Path("artifacts"),
        help="artifact root the study was run into, and where the tables go (default: artifacts/)",
    )

    v = sub.add_parser(
        "verify",
        help="fly every finished case of a study through "
        "instantaneous channels: is Q really met? "
        "(<out>/<study>/verify/)",
    )
    v.add_argument("study", metavar="STUDY", help="study name or path to a .toml (an SCA study)")
    v.add_argument(
        "--flights",
        type=int,
        default=None,
        metavar="F",
        help="simulated flights per case (default: the study's [verify] flights, 1000)",
    )
    v.add_argument(
        "--los",
        action="append",
        choices=VERIFY_MODELS["los"],
        default=None,
        help="LoS probability: fixed (the closed form's p_U, p_I) or geometric "
        "(eq. (6) at q[n]); repeat for both (default: the study's [verify] los)",
    )
    v.add_argument(
        "--blockage",
        action="append",
        choices=VERIFY_MODELS["blockage"],
        default=None,
        help="LoS states drawn per segment (independent) or once per flight and "
        "grid cell (static); repeatable (default: the study's [verify] blockage)",
    )
    v.add_argument(
        "--blockage-cell-m",
        type=float,
        default=None,
        metavar="M",
        help="side of a static-blockage cell [m] (default: the study's [verify] "
        "blockage_cell_m, 10 unless set)",
    )
    v.add_argument(
        "--seed",
        type=_int_arg,
        default=None,
        metavar="S",
        help="seed of the flights (default: the study's [verify] seed)",
    )
    v.add_argument("--force", action="store_true", help="recompute verifications already archived")
    v.add_argument(
        "--out",
        type=_path,
        default=Path("artifacts"),
        help="artifact root the study was run into (default: artifacts/)",
    )
    return p


def _existing_ancestor(flag: str, path: Path, start: Path | None = None) -> Path:
    """The nearest existing one of ``start`` (default ``path``) and its parents, which must be
    a directory (else a UsageError naming ``flag`` and ``path``: a path under a regular file,
    a symlink loop)."""
    p = path if start is None else start
    while True:
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):
            if p.parent == p:
                return p
            p = p.parent
            continue
        except OSError as e:
            raise UsageError(f"{flag} {path}: {p}: {e.strerror}") from None
        if not stat.S_ISDIR(st.st_mode):
            what = "exists and is not a directory" if p == path else f"{p} is not a directory"
            raise UsageError(f"{flag} {path}: {what}")
        return p


def _check_writable(d: Path) -> None:
    """An OSError (exit 1) if this process cannot create files in directory ``d``."""
    import errno

    try:
        read_only = bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        read_only = False
    if read_only:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(d))
    if not os.access(d, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(d))


def _check_out(out: Path, folders=(), write: bool = True) -> None:
    """Before anything is written: ``--out`` is a directory or can be created as one (else
    UsageError, exit 2); if ``write``, its nearest existing folder is writable (else OSError,
    exit 1); each of ``folders`` under it (study folders, ``figures``, ``.claims``) that exists
    is a directory inside ``--out`` (a symlink loop or a link to elsewhere: OSError, exit 1)."""
    from pipeline.store import safeio

    anc = _existing_ancestor("--out", out)
    if write:
        _check_writable(anc)
    if anc == out:
        for f in folders:
            safeio.check_folder(out / f, out)


def _check_save(path: Path) -> None:
    """``replay --save PATH``: a file path whose folder is (or can be) a directory."""
    if os.path.isdir(path):
        raise UsageError(
            f"--save {path}: is a directory; expected a file name such as {path / 'replay.rrd'}"
        )
    if path.suffix != ".rrd":
        # a typo such as --save <the archive>.mcap replaced the record with a view
        raise UsageError(f"--save {path}: expected a file name ending in .rrd")
    anc = _existing_ancestor("--save", path, path.parent)
    _check_writable(anc)


def _cluster_spec(a, scheduler: str | None):
    """``--cluster``, ``--cluster-jobs`` and ``--cluster-option`` of ``run`` checked (a
    UsageError naming what is wrong): a :class:`pipeline.run.executor.JobQueueSpec`, or None
    without ``--cluster``."""
    if a.cluster is None:
        for flag, given in (
            ("--cluster-jobs", a.cluster_jobs is not None),
            ("--cluster-option", bool(a.cluster_option)),
        ):
            if given:
                raise UsageError(f"{flag} needs --cluster (e.g. --cluster slurm)")
        return None
    if a.jobs is not None:
        raise UsageError(
            f"--jobs {a.jobs} and --cluster {a.cluster} exclude each other: the cluster's "
            f"jobs run the cases (--cluster-jobs N sets how many)"
        )
    if a.scheduler is not None:  # $PIPELINE_SCHEDULER is a default that --cluster overrides
        raise UsageError(
            f"--scheduler {scheduler} and --cluster {a.cluster} exclude each other: "
            f"--cluster starts its own scheduler"
        )
    from pipeline.run import executor

    n = a.cluster_jobs if a.cluster_jobs is not None else executor.DEFAULT_CLUSTER_JOBS
    if n < 1:
        raise UsageError(f"--cluster-jobs {n}: expected an integer >= 1")
    try:
        options = executor.jobqueue_options(a.cluster, a.cluster_option)
    except (ImportError, ValueError) as e:
        raise UsageError(str(e)) from None
    return executor.JobQueueSpec(a.cluster, n, options)


def cmd_run(a) -> int:
    from pipeline.study.load import load_study

    if a.jobs is not None and a.jobs < 1:
        raise UsageError(f"--jobs {a.jobs}: expected an integer >= 1")
    from pipeline.run.executor import SCHEDULER_ENV, scheduler_address

    try:
        # $PIPELINE_SCHEDULER is a default that --cluster overrides: not even read then
        scheduler = None if a.cluster and a.scheduler is None else scheduler_address(a.scheduler)
    except ValueError as e:
        where = "--scheduler" if a.scheduler is not None else f"${SCHEDULER_ENV}"
        raise UsageError(f"{where}: {e}") from None
    if a.wait_workers is not None and not (a.wait_workers >= 0 and a.wait_workers < 1e7):
        raise UsageError(f"--wait-workers {a.wait_workers:g}: expected seconds from 0 to 1e7")
    cluster = _cluster_spec(a, scheduler)
    if cluster is not None:
        scheduler = None
    if a.wait_workers is not None and scheduler is None and cluster is None:
        raise UsageError(
            "--wait-workers needs --scheduler or --cluster (the embedded cluster starts its "
            "own workers)"
        )
    if scheduler is not None and a.jobs is not None:
        raise UsageError(
            f"--jobs {a.jobs} and a Dask scheduler ({scheduler}) exclude each "
            f"other: the scheduler's workers run the cases"
        )
    if a.rerun_url is not None and a.rerun != "connect":
        raise UsageError(f"--rerun-url needs --rerun connect (got --rerun {a.rerun})")
    if a.rerun_url is not None:
        check_rerun_url(a.rerun_url)
    _check_out(a.out, write=False)
    if a.study in ("all", "paper"):
        if a.overrides:
            raise UsageError(f"--set applies to one study, not to '{a.study}'")
        studies = load_bundled_studies(paper_only=a.study == "paper")
    else:
        studies = [load_study(a.study, a.overrides)]  # validates everything; writes nothing
    from pipeline.store.casestore import CLAIMS_DIR

    _check_out(a.out, [s.name for s in studies] + ["figures", CLAIMS_DIR])
    from pipeline.run import sweep

    jobs = a.jobs if a.jobs is not None else sweep.default_jobs()
    with _terminate_as_interrupt() as got:
        try:
            rc = _run_and_draw(a, studies, jobs, scheduler, cluster)
        except KeyboardInterrupt:
            if not got:
                raise
            print(f"error: stopped by signal {got[0]}", file=sys.stderr)
            rc = 130
    return 128 + got[0] if got and rc == 130 else rc


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM and SIGHUP (a batch allocation's end, ``timeout``, a lost ssh session) stop a
    run as a Ctrl-C does: they send this process SIGINT, so that its deferral while a case is
    archived and while a cluster starts applies, run.json is written and a cluster's jobs
    are cancelled.  Yields the signals received; the run's exit code is then 128 + it."""
    got: list[int] = []

    def handler(signum, frame):
        got.append(signum)
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # a background job
            raise KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGINT)

    old = {}
    try:
        for sig in (signal.SIGTERM, signal.SIGHUP):
            old[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread (an API caller's thread): left as they are
        pass
    try:
        yield got
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _run_and_draw(a, studies, jobs: int, scheduler, cluster) -> int:
    """``run``'s sweep, then its figures."""
    from pipeline.run import sweep

    rc = int(
        sweep.run_studies(
            studies,
            out=a.out,
            force=a.force,
            jobs=jobs,
            rerun=a.rerun,
            rerun_url=a.rerun_url,
            scheduler=scheduler,
            wait_workers_s=a.wait_workers,
            cluster=cluster,
        )
    )
    if rc not in (0, 1):  # bad input or interrupted: no figures
        return rc
    from pipeline.report import style
    from pipeline.report.run_figures import draw_figures

    style.CACHE_UNDER_OUT = True  # this process draws into one --out only
    try:
        return max(rc, draw_figures(studies, a.out, redraw=a.force, overridden=bool(a.overrides)))
    except KeyboardInterrupt:  # every case is archived; only figures were being drawn
        same = " with the same --set" if a.overrides else ""
        print(
            f"interrupted while drawing the figures: every case is archived (run.json); "
            f"'python -m pipeline run {a.study} --out {a.out}'{same} draws them without "
            f"recomputing",
            file=sys.stderr,
        )
        return 130


#: URL schemes of a Rerun gRPC proxy (RecordingStream.connect_grpc); the path is /proxy
RERUN_URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")


def check_rerun_url(url: str) -> None:
    """A UsageError unless ``url`` is a Rerun gRPC proxy address,
    ``rerun+http://HOST:PORT/proxy`` (or ``rerun://``, ``rerun+https://``)."""
    from urllib.parse import urlsplit

    example = "e.g. rerun+http://127.0.0.1:9876/proxy"
    try:
        u = urlsplit(url)
        port = u.port  # a malformed port raises ValueError
    except ValueError as e:
        raise UsageError(f"--rerun-url {url!r}: not a URL ({e}); expected {example}") from None
    if u.scheme not in RERUN_URL_SCHEMES:
        raise UsageError(
            f"--rerun-url {url!r}: the scheme must be one of "
            f"{', '.join(s + '://' for s in RERUN_URL_SCHEMES)}; {example}"
        )
    if not u.hostname:
        raise UsageError(f"--rerun-url {url!r}: no host; expected {example}")
    if u.path != "/proxy" or u.query or u.fragment:
        raise UsageError(f"--rerun-url {url!r}: the path must be /proxy; {example}")
    if port == 0:
        raise UsageError(f"--rerun-url {url!r}: port 0 is not a port to connect to; {example}")


def load_bundled_studies(paper_only: bool = False) -> list:
    """Every bundled study file (``pipeline/studies/``), or with ``paper_only`` those of the
    paper's Figs. 1-7 (``pipeline.study.load.PAPER_STUDIES``), validated (the first bad one raises
    ConfigError)."""
    from pipeline.study.load import PAPER_STUDIES, STUDIES_DIR, load_study

    paths = sorted(STUDIES_DIR.glob("*.toml"))
    if paper_only:
        paths = [p for p in paths if p.stem in PAPER_STUDIES]
    if not paths:
        raise UsageError(f"run {'paper' if paper_only else 'all'}: no study files in {STUDIES_DIR}")
    return [load_study(str(p)) for p in paths]


def cmd_list(a) -> int:
    _check_out(a.out, write=False)  # reads only; an --out under a file is still bad input
    from pipeline.report.listing import list_studies

    return int(list_studies(a.out))


def cmd_report(a) -> int:
    _check_out(a.out, ["figures"])
    from pipeline.report import build_report, style

    style.CACHE_UNDER_OUT = True  # this process draws into one --out only
    return int(build_report(a.out, a.allow_missing))


def cmd_replay(a) -> int:
    if not a.archive.is_file():
        raise UsageError(f"{a.archive}: no such archive")
    if a.save is not None:
        _check_save(a.save)
    from pipeline.run.live import replay

    return int(replay(a.archive, a.save, a.spawn))


def cmd_diff(a) -> int:
    import math

    for name, v in (("--rtol", a.rtol), ("--atol", a.atol)):
        if v is not None and (not math.isfinite(v) or v < 0):
            raise UsageError(f"{name} {v}: expected a finite number >= 0")
    custom = a.rtol is not None or a.atol is not None
    if custom and a.profile is not None:
        raise UsageError(
            f"--profile {a.profile} and --rtol/--atol exclude each other "
            f"(--rtol/--atol define a custom profile)"
        )
    for p in (a.a, a.b):
        if not p.exists():
            raise UsageError(f"{p}: no such archive, study folder or artifact root")
    from pipeline.diff import main as diff_main

    return int(diff_main(a.a, a.b, a.rtol, a.atol, profile=a.profile or "physical"))


def cmd_bench(a) -> int:
    if a.compile:
        if a.out is not None or a.jobs is not None or a.overrides or a.as_json:
            raise UsageError(
                "--compile takes no --out, --jobs, --set or --json (it measures the default "
                "scenario and prints a table)"
            )
        from pipeline.bench import measure_compile

        measure_compile()
        return 0
    if a.initial:
        if a.out is not None or a.jobs is not None or a.overrides:
            raise UsageError("--initial takes no --out, --jobs or --set (it runs fig7 as it is)")
        from pipeline.bench import bench_initial

        return int(bench_initial("fig7", a.as_json))
    if a.executor is not None:
        if a.out is not None or a.jobs is not None:
            raise UsageError(
                "--executor takes no --out or --jobs (it runs 1 and 2 workers in temporary folders)"
            )
        from pipeline.study.load import load_study

        load_study(a.executor, a.overrides)  # bad input: exit 2 before anything runs
        from pipeline.bench import bench_executor

        return int(bench_executor(a.executor, a.overrides, as_json=a.as_json))
    if a.sweep is not None:
        if a.out is not None or a.jobs is not None:
            raise UsageError(
                "--sweep takes no --out or --jobs (it runs in this process and writes nothing)"
            )
        from pipeline.study.load import load_study

        st = load_study(a.sweep, a.overrides)  # bad input: exit 2 before anything runs
        if st.kind not in ("sca", "deployments"):
            raise UsageError(
                f"bench --sweep {a.sweep}: a study of kind {st.kind!r} has no SCA "
                f"cases; expected a study of kind 'sca' or 'deployments'"
            )
        from pipeline.bench import bench_sweep

        return int(bench_sweep(a.sweep, a.overrides, as_json=a.as_json))
    if a.overrides:
        raise UsageError("--set applies to bench --executor and --sweep")
    if a.studies:
        if a.jobs is not None and a.jobs < 1:
            raise UsageError(f"--jobs {a.jobs}: expected an integer >= 1")
        if a.out is not None and os.path.lexists(a.out):
            raise UsageError(f"--out {a.out}: exists; the benchmark needs an empty cache")
        if a.out is not None:
            _check_out(a.out)  # under a file (exit 2), a loop or read-only above it (exit 1)
        from pipeline.bench import bench_studies

        return int(bench_studies(a.out, a.jobs, a.as_json))
    if a.out is not None or a.jobs is not None:
        raise UsageError("--out and --jobs apply to bench --studies")
    if a.verifier:
        if a.as_json:
            raise UsageError("--verifier takes no --json (it prints a table)")
        from pipeline.bench import bench_verifier
        from pipeline.study.schema import Scenario, SolverOptions

        return int(bench_verifier(Scenario(), SolverOptions()))
    from pipeline.bench import main as bench_main

    return int(bench_main(a.as_json))


def cmd_export(a) -> int:
    """``export STUDY``: every archive of the study verified and present (else exit 2 naming
    them), then results/iterates/trajectories/layouts.<fmt> in <out>/<study>/export/."""
    from pipeline.api import EXPORT_DIR, open_study, parquet_problem
    from pipeline.store.archive import ArchiveError

    if a.fmt == "parquet" and parquet_problem():
        raise UsageError(parquet_problem())
    _check_out(a.out, write=False)
    try:
        tables = open_study(a.study, out=a.out, allow_missing=False)
    except ArchiveError as err:
        raise UsageError(str(err)) from None
    _check_out(a.out, [tables.name, f"{tables.name}/{EXPORT_DIR}"])
    for path in tables.export(a.fmt):
        print(path)
    return 0


def cmd_verify(a) -> int:
    """``verify STUDY``: the study's [verify] settings, replaced by those given on the command
    line (each checked like the study's keys: exit 2, one line), then every finished case."""
    import dataclasses

    from pipeline.study.assemble import verify_from_dict
    from pipeline.study.cases import VERIFY_DIR
    from pipeline.study.load import load_study

    study = load_study(a.study)
    if study.kind not in ("sca", "deployments"):
        raise UsageError(
            f"verify {a.study}: a kind = {study.kind!r} study has no trajectories "
            f"to verify (verify reads SCA and deployments studies)"
        )
    given = {
        k: v
        for k, v in (
            ("flights", a.flights),
            ("los", a.los),
            ("blockage", a.blockage),
            ("blockage_cell_m", a.blockage_cell_m),
            ("seed", a.seed),
        )
        if v is not None
    }
    current = {
        k: list(v) if isinstance(v, tuple) else v
        for k, v in dataclasses.asdict(study.verify).items()
    }
    settings = verify_from_dict(
        f"{study.source} [verify] with the command line", dict(current, **given)
    )
    if a.blockage_cell_m is not None and "static" not in settings.blockage:
        raise UsageError(
            f"--blockage-cell-m applies to static blockage only, and this "
            f"verification uses blockage {', '.join(settings.blockage)} "
            f"(add --blockage static)"
        )
    _check_out(a.out, [study.name, f"{study.name}/{VERIFY_DIR}"])
    from pipeline.run.verify import verify_study

    return int(verify_study(study, a.out, settings.settings(), force=a.force))


COMMANDS = {
    "run": cmd_run,
    "list": cmd_list,
    "report": cmd_report,
    "replay": cmd_replay,
    "diff": cmd_diff,
    "bench": cmd_bench,
    "export": cmd_export,
    "verify": cmd_verify,
}


def _one_line(msg: object) -> str:
    return " ".join(str(msg).split())


def main(argv: list[str] | None = None) -> int:
    from pipeline.study.schema import ConfigError  # light: stdlib only at import time

    try:
        args = build_parser().parse_args(argv)
        rc = COMMANDS[args.verb](args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below
        return rc
    except (ConfigError, UsageError) as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (``diff A B | head``): no traceback; point stdout
        # at /dev/null so that the interpreter's final flush cannot raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a process killed by the signal reports
    except OSError as e:  # the environment: disk full, read-only folder, a link in the way
        from pipeline.store.safeio import describe

        print(f"error: {describe(e)}", file=sys.stderr)
        return EXIT_ENVIRONMENT
