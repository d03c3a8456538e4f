"""Fixtures shared by the tests."""

import pytest

from pipeline import solvers
from pipeline.run.synthetic import fake_stage


@pytest.fixture
def fake_solver(monkeypatch):
    """The runner solves every technique with :func:`pipeline.run.synthetic.fake_stage` during the
    test (undone after it).  Returns ``use(stage)``, which puts another stage in its place
    (a wrapper of the fake stage that changes its records, say) and returns it."""

    def use(stage=fake_stage):
        monkeypatch.setattr(solvers, "stage", stage)
        return stage

    use()
    return use
