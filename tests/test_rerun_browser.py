"""The Rerun web viewer of rerun-sdk loads a replayed recording in headless Chromium without
console errors and draws it (tests/browser/viewer.py does the work, on 127.0.0.1 only).

Slow (a browser renders on the CPU): ``pytest -m slow tests/test_rerun_browser.py``; skipped
without Chromium (``apt-get install chromium``).
"""

from pathlib import Path

import numpy as np
import pytest
from browser import viewer  # tests/browser/viewer.py (pytest puts tests/ on sys.path)

from pipeline.run.live import replay

pytestmark = pytest.mark.slow

#: the reference study's matching case at Q = 40 Mbit (tests/reference/study.toml)
ARCHIVE = Path(__file__).parent / "reference/archives/study/matching_Q40_719f6b33d376.mcap"


@pytest.fixture(scope="module")
def shown(tmp_path_factory):
    """One browser run for the module: the recording replayed from :data:`ARCHIVE`, opened
    in the web viewer; the report and the screenshot's path."""
    try:
        viewer.find_chromium()
    except viewer.NoChromium as e:
        pytest.skip(str(e))
    tmp = tmp_path_factory.mktemp("browser")
    rrd = tmp / "matching.rrd"
    assert replay(ARCHIVE, save=rrd) == 0
    png = tmp / "viewer.png"
    return viewer.check_recording(rrd, screenshot=png), png


def test_the_viewer_loads_the_whole_recording(shown):
    report, _ = shown
    assert report.panic is None
    assert report.fetched, report.fetches  # the HTTP server sent every byte of the .rrd
    # the viewer's own copy of its active recording holds every entity and time point
    assert report.loaded and not report.missing
    assert set(report.loaded) >= {"/world/trajectory", "/metrics/energy", "/solver/status"}
    assert report.loaded["/metrics/energy"] == report.expected["/metrics/energy"]


def test_no_console_errors_or_exceptions(shown):
    report, _ = shown
    assert report.exceptions == []
    assert [m.line() for m in report.errors] == []
    # the only requests off 127.0.0.1 are the listed ones, and they were refused
    assert all(viewer.refused(u) for u in report.external_requests), report.external_requests
    assert report.problems() == []


def test_the_screenshot_shows_the_viewer(shown):
    report, png = shown
    pixels = viewer.decode_png(png.read_bytes())
    assert pixels.shape[:2] == (viewer.SIZE[1], viewer.SIZE[0])
    rgb = pixels[..., :3].reshape(-1, 3)
    # not blank: the panels, plots and labels give many colours and a wide spread
    assert rgb.std() > 0.05
    assert len(np.unique((rgb * 255).round().astype(np.uint8), axis=0)) > 100
    # the data is drawn: bars and strips in the colours of UE 1 and UE 2 (pipeline/run/scene.py),
    # alone or blended with the white background, cover thousands of pixels; the viewer's own
    # UI is grey with a differently blue selection colour
    ue1, ue2 = _blends(rgb, (31, 119, 180)), _blends(rgb, (255, 127, 14))
    assert ue1 > 3000 and ue1 + ue2 > 5000, (ue1, ue2)


def test_the_viewer_lays_it_out_by_the_recording_s_blueprint(shown):
    """The views shown are the blueprint's (pipeline/run/scene.py), by name: the 3-D view and
    the y-up top view among them, not the viewer's automatic layout."""
    report, _ = shown
    assert {"model, z up [m]", "top view, x right, y up [m]"} <= report.expected_views
    assert report.blueprint_shown, (report.expected_views, report.shown_views)


def _blends(rgb, color) -> int:
    """Pixels of ``color`` blended with white (1 - pixel parallel to 1 - colour)."""
    d = 1 - rgb
    c = 1 - np.asarray(color) / 255
    n = np.linalg.norm(d, axis=1)
    return int(((n > 0.1) & (d @ c > 0.998 * n * np.linalg.norm(c))).sum())
