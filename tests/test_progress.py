"""The progress bar of a sweep (pipeline/run/progress.py)."""

from __future__ import annotations

from pipeline.run import sweep as S
from pipeline.run.progress import Progress, ProgressObserver
from pipeline.run.synthetic import demo_study
from pipeline.store import archive as A


def test_progress_observer_feeds_the_bar(tmp_path, fake_solver):
    import io

    st = demo_study(("matching",), (1.0, 2.0), name="fig7")
    log = io.StringIO()
    assert S.run_study(st, tmp_path, rerun="off", progress_stream=log) == 0
    lines = log.getvalue().splitlines()
    q1 = [l for l in lines if "matching Q=1 " in l]
    # not a TTY: one line per event; the iterates of the fake stage: 0..6, E = 150 * sum(T) - 1e-3 i
    assert q1[0].startswith("fig7 0/2: matching Q=1 ") and q1[0].endswith(": started")
    iters = [l for l in q1 if " it " in l and "(result" not in l]
    assert [l for l in q1 if "(result: converged at iteration 6)" in l]  # its outcome
    assert [int(l.split(" it ")[1].split()[0]) for l in iters] == list(range(7))
    arch = A.read_archive(next((tmp_path / "fig7").glob("matching_Q1_*.mcap")))
    assert iters[-1].endswith(f"E={arch.records[-1].energy_j:.1f} J")
    assert lines[-1].startswith("fig7 2/2: matching Q=2 ") and lines[-1].endswith(": done")
    # a cached case produces no progress line (its result line on stdout says it all)
    log2 = io.StringIO()
    assert S.run_study(st, tmp_path, rerun="off", progress_stream=log2) == 0
    assert log2.getvalue() == ""


def test_progress_bar_on_a_tty_redraws_one_line():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    s, out = Tty(), io.StringIO()
    p = Progress(
        {
            "fig3": [("id1", "matching Q=10"), ("id2", "matching Q=300")],
            "fig7": [("id1", "matching Q=10"), ("id3", "general Q=10")],
        },
        stream=s,
        out=out,
        width=200,
    )
    assert p.tty
    obs = ProgressObserver("id2", p.event)
    obs.on_start()
    obs.on_iterate(type("It", (), {"iteration": 14, "energy_j": 3401.25})())
    p.event(("done", "id1"))
    assert p.counts("fig3") == (1, 2) and p.counts("fig7") == (1, 2)  # a shared case
    p.result_line("[1/3] matching Q=10 id1 ok")
    p.close()
    text = s.getvalue()
    assert "\n" not in text[:-1] and text.count("\r") >= 3  # redrawn in place, newline at close
    last = text.rsplit("\r", 1)[-1]
    assert last.startswith("fig3 [###---] 1/2  fig7 [###---] 1/2  matching Q=300 it 14 E=3401.2 J")
    assert out.getvalue() == "[1/3] matching Q=10 id1 ok\n"
