"""pipeline.report.fig2: the figure is drawn from stored data only."""

import subprocess
import sys

from pipeline.report.fig2 import draw_fig2


def test_draw_fig2_writes_png_and_pdf(tmp_path):
    x = [0.0, 250.0, 500.0]
    curve = {
        "uav_x_m": x,
        "closed_form_mbps": [19.5, 23.1, 19.4],
        "closed_form_exact_moment_mbps": [19.5, 23.1, 19.4],
        "monte_carlo_mbps": [19.4, 23.0, 19.4],
        "monte_carlo_stderr_mbps": [0.04] * 3,
        "draws": 2000,
    }
    paths = draw_fig2(curve, {"q_U": [[250.0, 0.0]], "q_I": [[245.0, 0.0]]}, tmp_path)
    assert [p.name for p in paths] == ["fig2.png", "fig2.pdf"]
    assert all(p.parent == tmp_path / "figures" and p.stat().st_size > 1000 for p in paths)
    assert (tmp_path / "figures" / "fig2.pdf").read_bytes()[:4] == b"%PDF"


def test_report_never_imports_solvers_or_cvxpy():
    code = (
        "import sys, pipeline.report, pipeline.report.fig2; "
        "bad = [m for m in sys.modules if m.startswith(('pipeline.solvers', 'cvxpy'))]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
