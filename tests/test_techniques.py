"""One registry of techniques (pipeline/techniques.py): config, the solver dispatch, the
sweep's scheduling and the report's styles all read it."""
import importlib

import numpy as np
import pytest

from pipeline import solvers, techniques
from pipeline.config import ConfigError, Scenario, SolverOptions, study_from_dict
from pipeline.report import style
from pipeline.stage import Result


def test_every_entry_has_a_stage_and_a_style():
    assert techniques.NAMES == ("general", "matching", "low_complexity", "no_irs")
    for name, t in techniques.REGISTRY.items():
        assert callable(importlib.import_module(t.stage_module).stage), name
        assert style.TECHNIQUE_LABEL[name] == t.label and style.TECHNIQUE_COLOR[name] == t.color
        assert t.cost_weight > 0


def test_a_new_entry_is_all_it_takes(monkeypatch):
    """A technique added to the registry is accepted by config and dispatched by
    solvers.stage to its module's stage(); a name not in it is refused by both."""
    extra = techniques.Technique("toy", "Toy", "pipeline.testing", "C4", "-", "x", 0.01)
    monkeypatch.setitem(techniques.REGISTRY, "toy", extra)
    monkeypatch.setattr(techniques, "NAMES", techniques.NAMES + ("toy",))
    import pipeline.testing as testing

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
    (pipeline.stage.Observer), which the runner calls alike."""
    import inspect

    from pipeline.archive import ArchiveWriter
    from pipeline.live import _CaseView
    from pipeline.progress import ProgressObserver
    from pipeline.stage import Observer

    wanted = {n for n, _ in inspect.getmembers(Observer, inspect.isfunction) if not n.startswith("_")}
    assert wanted == {"on_iterate", "on_result", "close"}
    for cls in (ArchiveWriter, _CaseView, ProgressObserver):
        for name in wanted:
            params = list(inspect.signature(getattr(cls, name)).parameters)
            assert params[:1] == ["self"] and len(params) == 2, (cls.__name__, name, params)
