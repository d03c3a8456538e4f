"""One registry of techniques (pipeline/study/techniques.py): config, the solver dispatch, the
sweep's scheduling and the report's styles all read it."""

import importlib

import numpy as np
import pytest

from pipeline import solvers
from pipeline.report import style
from pipeline.study import cases as C
from pipeline.study import techniques
from pipeline.study.assemble import study_from_dict
from pipeline.study.schema import ConfigError, Scenario, SolverOptions
from pipeline.study.stage import Result


def test_every_entry_has_a_stage_in_the_solvers_layer():
    """solvers.stage imports the module by name, which import-linter cannot see: every
    registered stage must be a module of pipeline.solvers (the layer of the stages)."""
    assert techniques.NAMES == (
        "general",
        "matching",
        "low_complexity",
        "low_complexity_speed",
        "no_irs",
    )
    for name, t in techniques.REGISTRY.items():
        assert t.stage_module.startswith("pipeline.solvers."), name
        assert callable(importlib.import_module(t.stage_module).stage), name
        assert t.cost_weight > 0
    # the legends read the registry's labels
    assert [style.technique_label(n) for n in techniques.NAMES] == [
        "General IRS usage",
        "IRS matching",
        "Low complexity",
        "Low complexity, optimised speed and g",
        "No IRS",
    ]


def test_a_new_entry_is_all_it_takes(monkeypatch):
    """A technique added to the registry is accepted by config and dispatched by
    solvers.stage to its module's stage(); a name not in it is refused by both."""
    extra = techniques.Technique("toy", "Toy", "pipeline.run.synthetic", "C4", "-", "x", 0.01)
    monkeypatch.setitem(techniques.REGISTRY, "toy", extra)
    monkeypatch.setattr(techniques, "NAMES", techniques.NAMES + ("toy",))
    import pipeline.run.synthetic as testing

    def toy_stage(technique, sc, Q, options):
        return testing.fake_stage(technique, sc, Q, options, iterations=2)

    monkeypatch.setattr(testing, "stage", toy_stage, raising=False)
    study = study_from_dict({"techniques": ["toy"], "sweep": {"Q_mbit": [1.0]}}, "t", "t.toml")
    assert study.techniques == ("toy",)
    recs = list(solvers.stage("toy", Scenario(), np.full(3, 1.0), SolverOptions()))
    assert isinstance(recs[-1], Result) and recs[-1].iterations == 2
    with pytest.raises(ConfigError, match="unknown technique 'nope'"):
        study_from_dict({"techniques": ["nope"], "sweep": {"Q_mbit": [1.0]}}, "t", "t.toml")
    with pytest.raises(ValueError, match="unknown technique"):
        solvers.stage("nope", Scenario(), np.full(3, 1.0), SolverOptions())


def test_every_sink_is_one_observer_protocol():
    """The archive writer, the Rerun view and the progress bar offer the same three methods
    (pipeline.study.stage.Observer), which the runner calls alike."""
    import inspect

    from pipeline.run.live import _CaseView
    from pipeline.run.progress import ProgressObserver
    from pipeline.store.archive import ArchiveWriter
    from pipeline.study.stage import Observer

    wanted = {
        n: len(inspect.signature(f).parameters)
        for n, f in inspect.getmembers(Observer, inspect.isfunction)
        if not n.startswith("_")
    }
    assert wanted == {"on_start": 1, "on_iterate": 2, "on_result": 2, "close": 2}
    for cls in (ArchiveWriter, _CaseView, ProgressObserver):
        for name, n in wanted.items():
            params = list(inspect.signature(getattr(cls, name)).parameters)
            assert params[:1] == ["self"] and len(params) == n, (cls.__name__, name, params)


def test_a_failing_view_never_fails_the_case(tmp_path, fake_solver, recwarn):
    """A view (not the archive) that raises in every call is one warning per call; the case
    still converges and its archive is complete."""
    from pipeline.run import runner as R
    from pipeline.run.synthetic import demo_study
    from pipeline.store import archive as A

    class Broken:
        def __getattr__(self, name):
            def fail(*a):
                raise RuntimeError(f"view broke in {name}")

            return fail

    case = C.expand_study(demo_study(("general",), (1.0,)))[0]
    o = R.run_case(case, tmp_path, progress=Broken(), log=lambda *a, **k: None)
    assert o.outcome == "converged" and A.read_archive(case.path(tmp_path)).result is not None
    msgs = [str(w.message) for w in recwarn if "view broke" in str(w.message)]
    assert any("on_start" in m for m in msgs) and any("close" in m for m in msgs)


def test_one_path_discretizer_for_both_algorithms():
    """solvers.path.discretize_path: equal segments per leg, at most Delta_max (times the
    headroom), zero-length legs add none, every waypoint copied exactly."""
    from pipeline.solvers.path import discretize_path

    wp = np.array([[0.0, 0.0], [0.3, 0.4], [0.3, 0.4], [3.3, 4.4]])
    q, at = discretize_path(wp, Delta_max=1.0)
    assert list(at) == [0, 1, 1, 6] and q.shape == (7, 2)
    assert all((q[i] == wp[k]).all() for k, i in enumerate(at))  # bit-exact waypoints
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert seg.max() <= 1.0 + 1e-12 and np.allclose(seg[1:], 1.0)
    q2, at2 = discretize_path(wp, Delta_max=1.0, headroom=1.0)
    assert list(at2) == [0, 1, 1, 11]  # ceil(2 x 5 m / 1 m): twice as many on the long leg
