"""A small, real artifact tree for the report tests.

Studies fig3, fig6 and fig7 are the reduced reference study (tests/reference/study.toml: 2
UEs, 2 IRSs, all four techniques at Q = 2 and 40 Mbit) and their archives are the committed
real-solver archives (case ids do not depend on the study name, so the same files serve
every study).  fig2 gets a synthetic rate curve written with the real ArchiveWriter.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "tests" / "reference"
SCA_STUDIES = ("fig3", "fig6", "fig7")


def make_tree(root: Path, rate: str = "mcap") -> tuple[Path, Path]:
    """(studies dir, out dir) under ``root``; ``rate``: "mcap", "json" or "none" (Fig. 2 data)."""
    from pipeline.store import archive
    from pipeline.store.provenance import provenance
    from pipeline.study.cases import expand_study
    from pipeline.study.load import load_study

    studies, out = root / "studies", root / "out"
    studies.mkdir(parents=True)
    for s in SCA_STUDIES:
        shutil.copy(REFERENCE / "study.toml", studies / f"{s}.toml")
        (out / s).mkdir(parents=True)
        for f in (REFERENCE / "archives" / "study").glob("*.mcap"):
            shutil.copy(f, out / s / f.name)
    (studies / "fig2.toml").write_text(
        'title = "Fig. 2 test"\nkind = "rate"\n[scenario]\nq_U = [[250.0, 0.0]]\n'
        "q_I = [[245.0, 0.0]]\n[rate]\npoints = 5\ndraws = 10\n",
        encoding="utf-8",
    )
    x = np.linspace(0.0, 500.0, 5)
    cf = 20.0 + 3.0 * np.exp(-(((x - 250.0) / 100.0) ** 2))
    curve = {
        "uav_x_m": x,
        "closed_form_mbps": cf,
        "closed_form_exact_moment_mbps": cf + 1e-4,
        "monte_carlo_mbps": cf - 0.05,
        "monte_carlo_stderr_mbps": np.full(5, 0.03),
        "draws": 10,
    }
    study = load_study(str(studies / "fig2.toml"))
    case = expand_study(study)[0]
    if rate == "mcap":
        w = archive.ArchiveWriter(
            case.path(out), case.meta(), study.scenario.to_dict(), provenance(["test"]), kind="rate"
        )
        w.on_rate_curve(curve)
        w.finish()
    elif rate == "json":
        import json

        (out / "fig2").mkdir(parents=True, exist_ok=True)
        (out / "fig2" / "rate_curve.json").write_text(
            json.dumps(
                {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in curve.items()}
            ),
            encoding="utf-8",
        )
    return studies, out


@pytest.fixture
def tree(tmp_path):
    """A fresh artifact tree (studies, out) that a test may damage."""
    return make_tree(tmp_path)


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """One full report over the tree, built in a subprocess that then lists the modules it
    imported: (studies, out, return code, stdout, stderr, imported solver modules)."""
    import json
    import subprocess
    import sys

    studies, out = make_tree(tmp_path_factory.mktemp("report"))
    code = (
        "import json, sys\n"
        "from pipeline.report import build_report\n"
        f"rc = build_report({str(out)!r}, False, {str(studies)!r})\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('cvxpy', 'clarabel')"
        " or m.startswith('pipeline.solvers'))\n"
        "print('MODULES=' + json.dumps(bad))\n"
        "sys.exit(rc)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    line = [l for l in r.stdout.splitlines() if l.startswith("MODULES=")]
    bad = json.loads(line[0][len("MODULES=") :]) if line else None
    return studies, out, r.returncode, r.stdout, r.stderr, bad


@pytest.fixture
def tree_with(tmp_path):
    """``tree_with(rate)``: a fresh tree whose Fig. 2 data are "mcap", "json" or "none"."""
    return lambda rate: make_tree(tmp_path, rate=rate)
