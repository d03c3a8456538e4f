"""The example notebook (examples/fig7_archives.ipynb) runs top to bottom with nbclient on a
copy of the committed reference archives and a verification of them, and is committed with
its outputs stripped."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "examples" / "fig7_archives.ipynb"
STUDY = ROOT / "tests" / "reference" / "study.toml"
ARCHIVES = ROOT / "tests" / "reference" / "archives" / "study"


def test_the_notebook_is_committed_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)


def test_the_notebook_runs_on_the_reference_archives(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    out = tmp_path / "out"
    shutil.copytree(ARCHIVES, out / "study")
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "verify", str(STUDY), "--out", str(out),
         "--flights", "50", "--los", "geometric", "--blockage", "static"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    # the kernel inherits these: the study, its --out, and matplotlib's cache under tmp
    monkeypatch.setenv("PIPELINE_STUDY", str(STUDY))
    monkeypatch.setenv("PIPELINE_OUT", str(out))
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    for var in ("JUPYTER_RUNTIME_DIR", "JUPYTER_DATA_DIR", "JUPYTER_CONFIG_DIR", "IPYTHONDIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))  # the kernel's files stay here
    before = sorted(p for p in out.rglob("*"))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    texts = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            assert o.output_type != "error", o
            texts.append(o.get("text", "") + str(o.get("data", {}).get("text/plain", "")))
    text = "\n".join(texts)
    assert "study: 8 cases, 0 missing" in text  # the reference study: 4 techniques x 2 Q
    assert "verification archives" in text and "P(Q met) per UE" in text
    images = sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))
    assert images >= 4  # Fig. 7, the trajectory, the iterates, the delivered data
    assert sorted(p for p in out.rglob("*")) == before  # it only reads
