"""The code fingerprint (pipeline/store/provenance.py) decides whether an archive was made by the
running code.  It covers what computes a result, by content: moving a module, splitting one,
rewording a docstring or an error message keeps every archive current; changing a number or
a default of the scenario recomputes."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from pipeline.store import provenance as P

PACKAGE = Path(P.__file__).resolve().parent.parent


@pytest.fixture
def copy(tmp_path):
    """A copy of the package's sources to edit."""
    dst = tmp_path / "pipeline"
    shutil.copytree(PACKAGE, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def _code(root):
    return P._fingerprint(P._CODE_SOURCES, root, extra=P._stage_modules())


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    path.write_text(text.replace(old, new), encoding="utf-8")


def test_the_copy_has_the_running_codes_fingerprint(copy):
    assert _code(copy) == P.code_fingerprint()
    assert P._fingerprint(P._VERIFIER_SOURCES, copy) == P.verifier_fingerprint()


def test_messages_docstrings_comments_and_moves_keep_the_fingerprint(copy):
    """Before: the fingerprint hashed file paths and all of config.py, so editing an error
    message or moving a module recomputed every case (hours for run all)."""
    before = _code(copy)
    # an error message of config's checks
    _edit(
        copy / "study" / "values.py",
        "a list of circles [[x, y, radius], ...] in metres",
        "a list of circles [[x, y, r], ...] [m]",
    )
    # a docstring and a comment of a solver
    _edit(
        copy / "solvers" / "refine.py",
        '"""The number of segments after one refinement',
        '"""# how many segments\n    The number of segments after one refinement',
    )
    # a module moved (model/rate.py -> model/rates.py) and every import of it
    (copy / "model" / "rate.py").rename(copy / "model" / "rates.py")
    for f in copy.rglob("*.py"):
        text = f.read_text(encoding="utf-8")
        moved = re.sub(r"(model|\.)\.rate import", r"\1.rates import", text)
        if moved != text:
            f.write_text(moved, encoding="utf-8")
    # a function moved to a module of its own (solvers/refine.next_N)
    src = (copy / "solvers" / "refine.py").read_text(encoding="utf-8")
    start = src.index("def next_N(")
    end = src.index("\n\n\n", start) + 3
    (copy / "solvers" / "growth.py").write_text(
        "import math\n\nfrom .refine import GROWTH\n\n\n" + src[start:end], encoding="utf-8"
    )
    (copy / "solvers" / "refine.py").write_text(
        src[:start] + src[end:] + "\nfrom .growth import next_N  # noqa: E402\n", encoding="utf-8"
    )
    assert _code(copy) == before


def test_a_number_of_a_solver_or_a_scenario_default_changes_it(copy):
    before = _code(copy)
    _edit(copy / "solvers" / "refine.py", "GROWTH = 1.5", "GROWTH = 1.6")
    changed = _code(copy)
    assert changed != before
    _edit(copy / "study" / "schema.py", "P_c: float = 0.1", "P_c: float = 0.2")
    assert _code(copy) not in (before, changed)


def test_the_verifiers_fingerprint_follows_delivery(copy):
    before = P._fingerprint(P._VERIFIER_SOURCES, copy)
    with open(copy / "model" / "delivery.py", "a", encoding="utf-8") as f:
        f.write("\nBLOCK_FLIGHTS_EXTRA = 2\n")
    assert P._fingerprint(P._VERIFIER_SOURCES, copy) != before
    assert _code(copy) == P.code_fingerprint()  # a plan does not depend on delivery.py


def test_what_an_import_binds_counts_and_where_a_package_module_lives_does_not():
    """A reviewer's report: imports had been dropped, so `from scipy.special import i0 as
    i0e` in place of `i0e` left the fingerprint unchanged."""
    D = P.definition_digests
    assert D("'''doc'''\nx = 1  # a note\n") == D("'''other doc'''\nx = 1\n")
    assert D("from scipy.special import i0e\n") != D("from scipy.special import i0 as i0e\n")
    assert D("import scipy.sparse as sp\n") != D("import numpy as sp\n")
    assert D("def f():\n    from math import isclose\n") != D(
        "def f():\n    from numpy import isclose\n"
    )
    # inside the package: a plain import of a definition adds nothing, an alias counts
    assert D("from .rate import f\n") == D("from ..model.rates import f\n") == []
    assert D("from .rate import f as g\n") != []
    assert D("def h():\n    from .rate import f\n") == D("def h():\n    from ..a.b import f\n")


def test_a_listed_name_that_is_gone_is_an_error_not_a_silent_gap():
    """A reviewer's report: SolverOptions moved out of config.py would have left the
    fingerprint without it, and a changed default would then be served stale."""
    with pytest.raises(ValueError, match="needs Scenario, SolverOptions each defined once"):
        P.definition_digests("class Scenario:\n    pass\n", ("Scenario", "SolverOptions"))
    assert len(P.definition_digests("A = 1\nB: int = 2\nC = 3\n", ("A", "B"))) == 2


def test_solved_statuses_and_the_technique_registry_are_part_of_it(copy):
    """A reviewer's report: which Clarabel statuses count as solved, and which stage module
    computes each technique, change numbers and were not fingerprinted."""
    before = _code(copy)
    _edit(copy / "study" / "outcomes.py", "SOLVED_STATUSES = (", "SOLVED_STATUSES = ('x', ")
    assert _code(copy) != before


def test_a_version_bump_keeps_every_case_id_and_archive(tmp_path, fake_solver, monkeypatch):
    """Before: the package version was part of every case id, so the first version bump
    would recompute everything and leave nothing for diff to match across versions.  A run
    under version 0.0.1, then one under 99.0: the same ids, every archive reused."""
    import json

    from pipeline.run import sweep as S
    from pipeline.run.synthetic import demo_study, fake_stage
    from pipeline.study import cases as C

    fake_solver(fake_stage)
    study = demo_study(("matching", "general"), (1.0, 2.0))
    monkeypatch.setattr(P, "package_version", lambda: "0.0.1")
    ids = [c.case_id for c in C.expand_study(study)]
    assert S.run_study(study, tmp_path, rerun="off") == 0
    monkeypatch.setattr(P, "package_version", lambda: "99.0")
    assert [c.case_id for c in C.expand_study(study)] == ids
    assert S.run_study(study, tmp_path, rerun="off") == 0
    log = json.loads((tmp_path / "demo" / "run.json").read_text(encoding="utf-8"))
    assert [c["obtained"] for c in log["cases"]] == ["archived"] * 4
    assert {c["case_id"] for c in log["cases"]} == set(ids)


def test_an_archive_whose_id_held_its_version_is_still_that_case(tmp_path):
    """Archives written while ids included the package version keep verifying as the case
    their name says (they are recomputed once for their code fingerprint, never rejected)."""
    from pipeline.study.cases import case_id, identity_from_dicts, identity_problem

    scenario, solver = {"P_c": 0.1}, {"backend": "direct"}
    old = case_id(identity_from_dicts("general", scenario, [1.0], solver, legacy_version="0.1.0"))
    case = {"case_id": old, "technique": "general", "Q_mbit": [1.0], "solver": solver}
    path = tmp_path / f"general_Q1_{old}.mcap"
    assert identity_problem(path, case, scenario, {"package_version": "0.1.0"}) is None
    # but an edited version record no longer gives that id
    assert "edited metadata" in identity_problem(path, case, scenario, {"package_version": "0.2.0"})


def test_the_order_of_a_functions_imports_does_not_count():
    """An import sorter reordered the imports inside solvers/cvxpy_problems._measure_compile
    and every archive would have been recomputed.  Imports that bind distinct names commute;
    a plain import of a package definition adds nothing (as at the top level); two imports
    of one name keep their order (the later wins)."""
    D = P.definition_digests
    f = "def f():\n    {}\n    {}\n    return g(1)\n"
    a, b = "from numpy import sqrt", "from math import pi"
    assert D(f.format(a, b)) == D(f.format(b, a))
    one = "def f():\n    from numpy import sqrt\n    return g(1)\n"
    assert D(f.format("from ..model.rate import g", a)) == D(one)
    assert D(f.format("from ..model.rate import h as g", a)) != D(one)
    same_name = ("from numpy import sqrt", "from math import sqrt")
    assert D(f.format(*same_name)) != D(f.format(*reversed(same_name)))
    # an import that is not in the run (after a statement) is not moved across it
    assert D("def f():\n    x = 1\n    from numpy import sqrt\n") != D(
        "def f():\n    from numpy import sqrt\n    x = 1\n"
    )


def test_type_annotations_do_not_count_but_a_dataclass_field_does():
    """Annotations for a type checker compute nothing; in a dataclass an annotated name is a
    field, so the statement itself still counts."""
    D = P.definition_digests
    assert D("def f(x: int, *a: str) -> float:\n    y: float = x\n    return y\n") == D(
        "def f(x, *a):\n    y: 'np.ndarray' = x\n    return y\n"
    )
    assert D("class S:\n    P_c: float = 0.1\n") == D("class S:\n    P_c: int = 0.1\n")
    assert D("class S:\n    P_c: float = 0.1\n") != D("class S:\n    P_c = 0.1\n")
    assert D("class S:\n    P_c: float = 0.1\n") != D("class S:\n    P_c: float = 0.2\n")


def test_a_techniques_stage_module_counts_its_colour_does_not(monkeypatch):
    """Before: the whole technique registry was hashed, so a new plot colour recomputed
    every archive."""
    import dataclasses

    from pipeline.study import techniques

    before = P._stage_modules()
    t = techniques.REGISTRY["general"]
    monkeypatch.setitem(techniques.REGISTRY, "general", dataclasses.replace(t, color="C9"))
    assert P._stage_modules() == before
    moved = dataclasses.replace(t, stage_module="pipeline.solvers.other")
    monkeypatch.setitem(techniques.REGISTRY, "general", moved)
    assert P._stage_modules() != before


def test_a_package_import_that_shadows_another_keeps_the_order():
    """A reviewer's report: the plain package import was dropped before the check for two
    imports of one name, so these two functions (sqrt from math, then the package's sqrt,
    and the reverse) hashed alike."""
    D = P.definition_digests
    f = "def f():\n    {}\n    {}\n    return sqrt(4.0)\n"
    a, b = "from math import sqrt", "from pipeline.model.channel import sqrt"
    assert D(f.format(a, b)) != D(f.format(b, a))


def test_a_custom_stage_has_its_own_fingerprint():
    """Reviewers' reports: archives made by run_study(..., stage=f) carried the registry's
    fingerprint (a plain run served them); then a functools.wraps copy of the dispatcher
    passed for it, two lambdas of one name shared one, and a functools.partial's differed
    in every process (its repr holds an address), failing every case on Dask workers."""
    import functools

    from pipeline import solvers
    from pipeline.run.runner import stage_fingerprint
    from pipeline.run.synthetic import fake_stage

    assert stage_fingerprint(solvers.DISPATCH) == P.code_fingerprint()
    fp = stage_fingerprint(fake_stage)
    assert fp != P.code_fingerprint() and fp == stage_fingerprint(fake_stage)
    wrapped = functools.wraps(solvers.DISPATCH)(lambda *a: fake_stage(*a))
    assert stage_fingerprint(wrapped) != P.code_fingerprint()
    two = lambda *a: fake_stage(*a, iterations=2)  # noqa: E731
    five = lambda *a: fake_stage(*a, iterations=5)  # noqa: E731
    assert stage_fingerprint(two) != stage_fingerprint(five)
    p3, p3_again = (functools.partial(fake_stage, iterations=3) for _ in range(2))
    assert stage_fingerprint(p3) == stage_fingerprint(p3_again)
    assert stage_fingerprint(p3) != stage_fingerprint(functools.partial(fake_stage, iterations=4))


def test_a_custom_stages_fingerprint_follows_its_module_and_holds_across_processes(tmp_path):
    """A reviewer's report: a stage defined in a module kept its fingerprint when a helper
    beside it changed, and the old archive was served.  Its whole module is part of it now,
    and it is the same in every process (a killed run of it resumes)."""
    import subprocess
    import sys

    mod = tmp_path / "mystage.py"
    text = (
        "from pipeline.run.synthetic import fake_stage\n"
        "ITER = 3\n"
        "def helper():\n    return ITER\n"
        "def stage(t, sc, Q, o):\n    return fake_stage(t, sc, Q, o, iterations=helper())\n"
    )
    code = (
        "import mystage\nfrom pipeline.run.runner import stage_fingerprint\n"
        "print(stage_fingerprint(mystage.stage))\n"
    )

    def fp():
        return subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path
        ).stdout

    mod.write_text(text)
    first = fp()
    assert first == fp()
    mod.write_text(text.replace("ITER = 3", "ITER = 5"))
    assert fp() != first


def test_two_imports_of_one_name_from_the_package_keep_their_modules_and_order():
    """A reviewer's report: two package imports of f from two modules were both recorded as
    (package).f, so swapping them (another f runs) kept the fingerprint."""
    D = P.definition_digests
    a, b = "from pipeline.model.power import f\n", "from pipeline.model.rate import f\n"
    assert sorted(D(a + b)) != sorted(D(b + a))
    fa, fb = "    from .power import f\n", "    from .rate import f\n"
    assert D("def g():\n" + fa + fb + "    return f()\n") != D(
        "def g():\n" + fb + fa + "    return f()\n"
    )


def test_two_top_level_imports_of_one_name_keep_their_order():
    """A reviewer's report: at module level `from math import sqrt` then `from numpy import
    sqrt` hashed like the reverse, though another sqrt runs."""
    D = P.definition_digests
    a, b = "from math import sqrt\n", "from numpy import sqrt\n"
    assert sorted(D(a + b)) != sorted(D(b + a))
    c, d = "from math import pi\n", "from numpy import e\n"
    assert sorted(D(c + d)) == sorted(D(d + c))  # distinct names: the order does not count


def test_a_stage_closures_state_does_not_change_its_fingerprint():
    """The digest of a stage is of its code, not of what it holds: a counting closure's
    list grows between runs (its archives were recomputed by every run), a callable
    object's attributes change."""
    from pipeline.run.runner import stage_fingerprint
    from pipeline.run.synthetic import fake_stage

    calls: list = []

    def counting(technique, sc, Q, options):
        calls.append(technique)
        return fake_stage(technique, sc, Q, options)

    before = stage_fingerprint(counting)
    calls.extend(["general"] * 3)
    assert stage_fingerprint(counting) == before

    class Stage:
        def __init__(self):
            self.n = 0

        def __call__(self, technique, sc, Q, options):
            self.n += 1
            return fake_stage(technique, sc, Q, options)

    s = Stage()
    fp = stage_fingerprint(s)
    s.n = 7
    assert stage_fingerprint(s) == fp != stage_fingerprint(counting)
