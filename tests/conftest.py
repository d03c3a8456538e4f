"""Fixtures shared by the tests."""

import pytest

from pipeline import solvers
from pipeline.run.synthetic import fake_stage


@pytest.fixture
def fake_solver(monkeypatch):
    """Runs that name no stage (the CLI's: ``python -m pipeline run`` has no stage argument)
    solve every technique with :func:`pipeline.run.synthetic.fake_stage` during the test
    (undone after it): it stands in for the registry's dispatch that
    :func:`pipeline.run.runner.default_stage` returns.  Library calls can pass
    ``stage=`` to ``run_study`` instead.  Returns ``use(stage)``, which puts another stage in
    its place (a wrapper of the fake stage that changes its records, say) and returns it."""

    def use(stage=fake_stage):
        monkeypatch.setattr(solvers, "stage", stage)
        return stage

    use()
    return use
