"""The figure registry (pipeline/study/figures.py): one entry per figure, read by the study
checks, the report's gathering and drawing, and report.md's captions."""

from __future__ import annotations

import importlib
import inspect

from pipeline.report import build
from pipeline.study.figures import PAPER_FIGURES, REGISTRY
from pipeline.study.load import load_study


def test_every_drawer_is_a_function_of_the_report_taking_data_out_and_name():
    for fig in REGISTRY.values():
        module, function = fig.drawer.split(":")
        assert module.startswith("pipeline.report."), fig.name
        draw = getattr(importlib.import_module(module), function)
        params = list(inspect.signature(draw).parameters)
        assert len(params) >= 2 and "name" in params, (fig.name, params)


def test_each_paper_study_has_the_kind_its_figure_draws():
    assert PAPER_FIGURES == tuple(f"fig{i}" for i in range(1, 8))
    for fig in REGISTRY.values():
        study = load_study(fig.sources[0]) if fig.name != "convergence" else None
        if study is not None:
            assert study.kind == fig.kind, fig.name
        if fig.companion:
            assert load_study(fig.companion).kind == "sca"


def test_the_captions_of_report_md_are_the_registrys():
    assert build.CAPTIONS == {n: f.caption for n, f in REGISTRY.items()}
    assert all(c.strip() for c in build.CAPTIONS.values())


def test_a_study_names_a_registered_figure_of_its_kind():
    import pytest

    from pipeline.study.assemble import study_from_dict
    from pipeline.study.schema import ConfigError

    sca = {"techniques": ["general"], "sweep": {"Q_mbit": [1.0]}}
    with pytest.raises(ConfigError, match="allowed: fig1, fig2, fig3"):
        study_from_dict(dict(sca, figure="fig9"), "t", "t.toml")
    assert study_from_dict(dict(sca, figure="convergence"), "t", "t.toml").figure == "convergence"
