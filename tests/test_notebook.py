"""The example notebook (examples/fig7_archives.ipynb) runs top to bottom with nbclient, as
Jupyter runs it (the kernel in the notebook's folder, relative paths taken from the
repository's root), on a copy of the committed reference archives and a verification of
them; it writes nothing, and is committed with its outputs stripped."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import nbclient
import nbformat
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "examples" / "fig7_archives.ipynb"
STUDY = ROOT / "tests" / "reference" / "study.toml"
ARCHIVES = ROOT / "tests" / "reference" / "archives" / "study"


def test_the_notebook_is_committed_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)


def _snapshot(folder: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*")}


def test_the_notebook_runs_on_the_reference_archives(tmp_path, monkeypatch):
    # a repository root of its own: the notebook in examples/, the archives under the
    # default --out, artifacts/ (the notebook finds the root by its pyproject.toml)
    root = tmp_path / "repo"
    (root / "examples").mkdir(parents=True)
    (root / "pyproject.toml").write_text("")
    shutil.copy(NOTEBOOK, root / "examples")
    out = root / "artifacts"
    shutil.copytree(ARCHIVES, out / "study")
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "verify", str(STUDY), "--out", str(out),
         "--flights", "50", "--los", "geometric", "--blockage", "static"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    monkeypatch.setenv("PIPELINE_STUDY", str(STUDY.relative_to(ROOT)))  # relative to root
    (root / "tests" / "reference").mkdir(parents=True)
    shutil.copy(STUDY, root / "tests" / "reference" / "study.toml")
    monkeypatch.delenv("PIPELINE_OUT", raising=False)  # the default, artifacts/
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    for var in ("JUPYTER_RUNTIME_DIR", "JUPYTER_DATA_DIR", "JUPYTER_CONFIG_DIR", "IPYTHONDIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))  # the kernel's files stay here
    before = _snapshot(root)
    nb = nbformat.read(root / "examples" / NOTEBOOK.name, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(root / "examples")}},  # where Jupyter starts it
    )
    client.execute()
    outputs = [o for c in nb.cells for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "\n".join(
        o.get("text", "") + str(o.get("data", {}).get("text/plain", "")) for o in outputs
    )
    assert "study: 8 cases, 0 missing" in text  # the reference study: 4 techniques x 2 Q
    ref = pd.DataFrame(
        __import__("pipeline").open_study(str(STUDY), out=out, allow_missing=False).results
    )
    assert f"sum of E_tot: {ref.energy_j.sum():.9e} J" in text  # the archives' own numbers
    assert "8 verification archives" in text and "P(Q met) per UE" in text  # one per case
    images = sum("image/png" in o.get("data", {}) for o in outputs)
    assert images == 4  # Fig. 7, the trajectory, the iterates, the delivered data
    assert _snapshot(root) == before  # it only reads
