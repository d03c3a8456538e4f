"""Writes stay inside --out and never follow links; bad paths and a hostile environment end in
one line (exit 2 input, exit 1 environment) with nothing half-written (pipeline.store.safeio)."""

import errno
import json
import os
import stat
import subprocess
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.run import runner as R
from pipeline.run import sweep as S
from pipeline.run.synthetic import demo_study
from pipeline.store import archive as A
from pipeline.store import safeio
from pipeline.store.casestore import CLAIMS_DIR, link_archive
from pipeline.study import cases as C
from pipeline.study.load import load_study
from pipeline.study.schema import ConfigError

STUDY = """techniques = ["matching"]
figure = "fig7"
[sweep]
Q_mbit = [1.0]
"""


@pytest.fixture
def setup(tmp_path, fake_solver):
    """A one-case study file ``demo.toml`` (drawn as figures/demo_fig7), its case, an empty
    --out and a victim file outside --out that no write may touch."""
    study = tmp_path / "demo.toml"
    study.write_text(STUDY)
    (case,) = C.expand_study(load_study(str(study)))
    out = tmp_path / "out"
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"not yours\n")
    return study, case, out, victim


def _run(study, out, *extra):
    return main(["run", str(study), "--out", str(out), "--jobs", "1", "--rerun", "off", *extra])


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _leftovers(root: Path) -> list:
    """Temporaries of atomic writes left anywhere under ``root``."""
    return [p for p in root.rglob(".*.partial")] if root.exists() else []


# ------------------------------------------------------------------ links are not followed


def test_symlink_at_the_archive_partial_is_replaced_not_followed(setup, capsys):
    study, case, out, victim = setup
    path = case.path(out)
    path.parent.mkdir(parents=True)
    A.partial_path(path).symlink_to(victim)
    assert _run(study, out) == 0
    assert victim.read_bytes() == b"not yours\n"
    assert not os.path.lexists(A.partial_path(path))
    assert not path.is_symlink() and A.read_archive(path).result.converged


def test_stale_partial_and_hard_linked_partial(setup, capsys):
    study, case, out, victim = setup
    path = case.path(out)
    path.parent.mkdir(parents=True)
    os.link(victim, A.partial_path(path))  # another name of a file outside --out
    assert _run(study, out) == 0
    assert victim.read_bytes() == b"not yours\n" and A.read_archive(path).result is not None
    # a plain stale .partial (a killed run) is claimed, emptied and written
    A.partial_path(path).write_bytes(b"\x89MCAP0\r\nstale")
    assert _run(study, out, "--force") == 0
    assert not os.path.lexists(A.partial_path(path)) and A.read_archive(path).result is not None


def test_symlinks_at_run_json_stamp_figures_and_claim_are_not_followed(setup, capsys):
    study, case, out, victim = setup
    folder = out / "demo"
    (out / "figures").mkdir(parents=True)
    (out / CLAIMS_DIR).mkdir()
    folder.mkdir()
    links = [
        folder / "run.json",
        folder / "figures.json",
        out / "figures" / "demo_fig7.png",
        out / "figures" / "demo_fig7.pdf",
        out / CLAIMS_DIR / f"{case.case_id}.lock",
    ]
    for ln in links:
        ln.symlink_to(victim)
    assert _run(study, out) == 0, capsys.readouterr().err
    assert victim.read_bytes() == b"not yours\n"
    for ln in links:
        assert ln.is_file() and not ln.is_symlink(), ln
    assert json.loads((folder / "run.json").read_text())["study"] == "demo"
    assert json.loads((folder / "figures.json").read_text())["figures"]
    assert (out / "figures" / "demo_fig7.png").read_bytes()[:4] == b"\x89PNG"
    assert not _leftovers(out)


def test_symlink_at_the_rrd_partial_is_not_followed(setup, capsys):
    study, case, out, victim = setup
    path = case.path(out)
    path.parent.mkdir(parents=True)
    rrd = path.with_suffix(".rrd")
    Path(str(rrd) + ".partial").symlink_to(victim)
    assert main(["run", str(study), "--out", str(out), "--jobs", "1", "--rerun", "save"]) == 0
    assert victim.read_bytes() == b"not yours\n"
    assert rrd.is_file() and not rrd.is_symlink() and rrd.read_bytes()[:4] == b"RRF2"


def test_study_folder_linked_outside_out_is_refused(setup, tmp_path, capsys):
    study, case, out, victim = setup
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out.mkdir()
    (out / "demo").symlink_to(elsewhere)
    assert _run(study, out) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "outside the artifact root" in line and str(out / "demo") in line
    assert list(elsewhere.iterdir()) == []
    with pytest.raises(safeio.UnsafePath, match="outside the artifact root"):  # the writer too
        A.ArchiveWriter(case.path(out), case.meta(), {}, {}, root=out)
    assert list(elsewhere.iterdir()) == []


def test_cache_sources_outside_out_are_not_linked(setup, tmp_path, capsys):
    study, case, out, victim = setup
    other_out = tmp_path / "other_out"
    R.run_case(case, other_out)  # a good archive of this case, outside --out
    src = case.path(other_out)
    out.mkdir()
    (out / "other").symlink_to(other_out / "demo")  # a study folder linked to elsewhere
    (out / "demo").mkdir()
    case.path(out).symlink_to(src)  # and the case's own name linked to it
    before = src.read_bytes()
    assert _run(study, out) == 0
    own = case.path(out)
    assert not own.is_symlink() and not os.path.samefile(own, src)  # computed here
    assert src.read_bytes() == before and "computed" in capsys.readouterr().out
    with pytest.raises(safeio.UnsafePath):  # never a link or copy source
        link_archive(out / "other" / src.name, out / "x" / src.name, out)


def test_a_lock_keeps_a_shared_file_and_a_private_one_replaces_it(tmp_path):
    """A claim lock (not written into) keeps a hard-linked file and refuses a FIFO; a
    ``private`` one (the archive's .partial, written into) replaces both; a held lock is
    BlockingIOError."""
    victim = tmp_path / "victim"
    victim.write_bytes(b"not yours\n")
    shared = tmp_path / "shared.lock"
    os.link(victim, shared)
    fd = safeio.open_locked(shared)
    os.close(fd)
    assert os.path.samefile(victim, shared)
    fd = safeio.open_locked(shared, private=True)
    with pytest.raises(BlockingIOError):
        safeio.open_locked(shared, private=True)
    os.close(fd)
    assert not os.path.samefile(victim, shared) and victim.read_bytes() == b"not yours\n"
    fifo = tmp_path / "fifo.lock"
    os.mkfifo(fifo)
    with pytest.raises(safeio.UnsafePath, match="fifo.lock: not a regular file"):
        safeio.open_locked(fifo)
    os.close(safeio.open_locked(fifo, private=True))
    assert fifo.is_file()


def test_a_copy_in_place_of_a_link_keeps_data_mode_and_times(tmp_path, monkeypatch):
    src = tmp_path / "a" / "x.mcap"
    src.parent.mkdir()
    src.write_bytes(b"archive bytes" * 1000)
    os.chmod(src, 0o600)
    os.utime(src, ns=(1_000_000_000, 2_000_000_123))

    def no_link(*a, **k):
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", no_link)
    dst = tmp_path / "b" / "x.mcap"
    dst.parent.mkdir()
    dst.symlink_to(src)
    assert safeio.link_or_copy(src, dst, tmp_path) == "copy"
    st = os.lstat(dst)
    assert not dst.is_symlink() and dst.read_bytes() == src.read_bytes()
    assert (st.st_mode & 0o777, st.st_mtime_ns) == (0o600, 2_000_000_123)
    assert not _leftovers(tmp_path)


# ----------------------------------------------------------------------- study names


@pytest.mark.parametrize(
    "filename",
    [
        "..toml",
        "...toml",
        "a b.toml",
        "x$y.toml",
        ".claims.toml",
        "figures.toml",
        "report.md.toml",
        ".hidden.toml",
    ],
)
def test_study_name_must_be_a_plain_folder_name(tmp_path, filename, capsys):
    p = tmp_path / "studies" / filename
    p.parent.mkdir()
    p.write_text(STUDY)
    out = tmp_path / "studies" / "out"
    assert main(["run", str(p), "--out", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "study name" in line and str(p) in line
    assert sorted(os.listdir(tmp_path / "studies")) == [filename]  # nothing written anywhere
    with pytest.raises(ConfigError, match="study name"):
        load_study(str(p))


# --------------------------------------------------------------- --out and the environment


def test_out_empty_or_under_a_regular_file_is_exit_2(tmp_path, setup, capsys):
    study, case, out, victim = setup
    assert main(["run", str(study), "--out", ""]) == 2
    assert "--out: expected a path, got an empty string" in _one_error_line(capsys.readouterr().err)
    assert main(["report", "--out", ""]) == 2
    capsys.readouterr()
    assert _run(study, victim / "x") == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{victim} is not a directory" in line
    assert victim.read_bytes() == b"not yours\n"


def _mount(*args) -> bool:
    r = subprocess.run(["mount", *args], capture_output=True)
    return r.returncode == 0


@pytest.fixture
def read_only_dir(tmp_path):
    """A read-only bind mount (works as root, where chmod does not stop writes)."""
    src, ro = tmp_path / "ro_src", tmp_path / "ro"
    src.mkdir()
    ro.mkdir()
    if not _mount("--bind", str(src), str(ro)):
        pytest.skip("cannot bind-mount here")
    try:
        if not _mount("-o", "remount,bind,ro", str(ro)):
            pytest.skip("cannot remount read-only here")
        yield ro
    finally:
        subprocess.run(["umount", "-l", str(ro)], capture_output=True)


def test_read_only_out_is_exit_1_before_the_run(setup, read_only_dir, capsys):
    study, case, out, victim = setup
    assert _run(study, read_only_dir) == 1
    assert "Read-only file system" in _one_error_line(capsys.readouterr().err)
    assert os.listdir(read_only_dir) == []


def test_read_only_study_folder_is_exit_1_mid_run(setup, tmp_path, capsys):
    study, case, out, victim = setup
    (out / "demo").mkdir(parents=True)
    if not _mount("--bind", str(tmp_path), str(out / "demo")) or not _mount(
        "-o", "remount,bind,ro", str(out / "demo")
    ):
        subprocess.run(["umount", "-l", str(out / "demo")], capture_output=True)
        pytest.skip("cannot make a read-only bind mount here")
    try:
        assert _run(study, out) == 1
        line = _one_error_line(capsys.readouterr().err)
        assert "Read-only file system" in line and str(out / "demo") in line
    finally:
        subprocess.run(["umount", "-l", str(out / "demo")], capture_output=True)
    assert os.listdir(out / "demo") == []


def test_permission_denied_out_is_exit_1(setup, monkeypatch, capsys):
    # as root no permission bit stops a write; os.access is what the check asks
    study, case, out, victim = setup
    out.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if Path(p) == out else real(p, m))
    assert _run(study, out) == 1
    assert f"{out}: Permission denied" in _one_error_line(capsys.readouterr().err)
    assert os.listdir(out) == []


@pytest.fixture
def full_disk(tmp_path):
    """A 256 KiB tmpfs, filled up (a full disk)."""
    d = tmp_path / "small"
    d.mkdir()
    if not _mount("-t", "tmpfs", "-o", "size=256k", "tmpfs", str(d)):
        pytest.skip("cannot mount a tmpfs here")
    try:
        with open(d / "filler", "wb", buffering=0) as fh:
            try:
                while True:
                    fh.write(b"\0" * 4096)
            except OSError as e:
                assert e.errno == errno.ENOSPC
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_full_disk_is_exit_1_and_leaves_no_temporary(setup, full_disk, capsys):
    study, case, out, victim = setup
    out = full_disk / "out"
    assert _run(study, out) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "No space left on device" in line and str(out / "demo") in line  # names the file
    assert not (out / "demo" / "run.json").exists()  # no half-written log under its name
    assert not _leftovers(out) and not list(out.rglob("*.mcap*"))  # nor a header-only .partial


def test_atomic_write_removes_its_temporary_when_the_write_fails(tmp_path, monkeypatch):
    target = tmp_path / "run.json"
    target.write_text("old")

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(OSError, match="No space left"):
        safeio.atomic_write_text(target, "new", root=tmp_path)
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["run.json"]


# ------------------------------------------------------------------------ symlink loops


def _loop(p: Path) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.symlink_to(p.name)  # points at itself


def test_symlink_loop_at_an_archive_in_report_is_exit_2_naming_it(tmp_path, capsys):
    out = tmp_path / "out"
    case = C.expand_study(load_study("fig7"))[0]
    _loop(case.path(out))
    assert main(["report", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert any(
        ln.startswith("error: study fig7: ")
        and case.case_id in ln
        and "Too many levels of symbolic links" in ln
        for ln in err.splitlines()
    ), err


def test_symlink_loop_at_figures_is_exit_1(setup, capsys):
    study, case, out, victim = setup
    _loop(out / "figures")
    assert main(["report", "--out", str(out)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert str(out / "figures") in line and "Too many levels of symbolic links" in line
    assert _run(study, out) == 1
    assert "Too many levels" in _one_error_line(capsys.readouterr().err)
    assert sorted(os.listdir(out)) == ["figures"]  # checked before the run: nothing written


# ------------------------------------------------------------------------ replay --save


@pytest.fixture
def archive(tmp_path, fake_solver):
    assert S.run_study(demo_study(("matching",), (2.0,)), tmp_path / "a", rerun="off") == 0
    return next((tmp_path / "a" / "demo").glob("*.mcap"))


def test_replay_save_under_a_file_or_to_a_directory_is_exit_2(archive, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["replay", str(archive), "--save", str(f / "x.rrd")]) == 2
    assert f"{f} is not a directory" in _one_error_line(capsys.readouterr().err)
    d = tmp_path / "dir"
    d.mkdir()
    assert main(["replay", str(archive), "--save", str(d)]) == 2
    assert "is a directory" in _one_error_line(capsys.readouterr().err)
    assert os.listdir(d) == [] and f.read_text() == "x"


def test_replay_save_through_a_link_and_on_a_full_disk(archive, tmp_path, full_disk, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    target = tmp_path / "r.rrd"
    target.symlink_to(victim)
    assert main(["replay", str(archive), "--save", str(target)]) == 0
    assert victim.read_text() == "keep" and not target.is_symlink()
    assert target.read_bytes()[:4] == b"RRF2"
    capsys.readouterr()
    assert main(["replay", str(archive), "--save", str(full_disk / "r.rrd")]) == 1
    assert "No space left on device" in _one_error_line(capsys.readouterr().err)
    assert sorted(os.listdir(full_disk)) == ["filler"]


def test_replay_save_onto_a_fifo_or_device_is_refused(tmp_path, capsys):
    """``replay --save /dev/full`` renamed a temporary over the device node; a name that holds
    a device, FIFO or socket is never replaced (exit 1, one line)."""
    ref = sorted(
        (Path(__file__).parent / "reference" / "archives" / "study").glob("general_*.mcap")
    )[0]
    fifo = tmp_path / "pipe.rrd"
    os.mkfifo(fifo)
    assert main(["replay", str(ref), "--save", str(fifo)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert str(fifo) in line and "not a regular file" in line
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and os.listdir(tmp_path) == ["pipe.rrd"]


def test_a_stale_rrd_partial_is_removed_by_a_run_without_rerun(tmp_path, fake_solver):
    """Ctrl-C during ``--rerun save`` leaves NAME.rrd.partial; the next run with --rerun off
    recomputes the case and removes it (it stayed behind before)."""
    from pipeline.run.synthetic import demo_study

    study = demo_study()
    case = C.expand_study(study)[0]
    stale = Path(str(case.path(tmp_path).with_suffix(".rrd")) + ".partial")
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"half a recording")
    assert S.run_study(study, tmp_path, rerun="off") == 0
    assert not os.path.lexists(stale) and case.path(tmp_path).is_file()


def test_matplotlibs_font_cache_stays_under_out(tmp_path):
    """Before: drawing a figure in a fresh home wrote matplotlib's font cache to
    ~/.cache/matplotlib, outside --out.  It goes to <out>/.cache/matplotlib now (a hidden
    folder, never a study's), unless MPLCONFIGDIR is set."""
    import subprocess
    import sys

    home, out = tmp_path / "home", tmp_path / "out"
    home.mkdir()
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MPLCONFIGDIR", "XDG_CACHE_HOME", "XDG_CONFIG_HOME")
    }
    env["HOME"] = str(home)
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", "fig1", "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert (out / "figures" / "fig1.png").is_file()
    assert list(home.rglob("*")) == []
    assert list((out / ".cache" / "matplotlib").glob("fontlist*.json"))
