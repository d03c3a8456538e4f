"""Layers point one way: the import-linter contracts in pyproject.toml (layers, and "the
report never imports a solver, cvxpy or clarabel") hold, so a new upward import fails CI."""

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_are_kept():
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"][
        "importlinter"
    ]["contracts"]
    assert {c["type"] for c in contracts} == {"layers", "forbidden"}
    exe = Path(sys.executable).with_name("lint-imports")
    p = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"Contracts: {len(contracts)} kept, 0 broken." in p.stdout


def test_every_module_is_in_a_layer():
    """A new module outside every layer would escape the contract: list them all."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"][
        "importlinter"
    ]
    layers = next(c for c in conf["contracts"] if c["type"] == "layers")["layers"]
    named = {m.strip() for layer in layers for m in layer.replace(":", "|").split("|")}
    top = {
        f"pipeline.{p.stem if p.is_file() else p.name}"
        for p in (ROOT / "pipeline").iterdir()
        if (p.suffix == ".py" and p.stem not in ("__init__", "__main__"))
        or (p.is_dir() and (p / "__init__.py").exists())
    }
    assert top - named == set(), f"modules in no layer: {sorted(top - named)}"
