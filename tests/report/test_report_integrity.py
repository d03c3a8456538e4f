"""report never serves an archive that is not the case its name says (pipeline/study/cases.py)."""

import os
import shutil

import pytest

from pipeline.report import build_report
from pipeline.study import cases as C
from pipeline.study.load import load_study


@pytest.mark.parametrize("how", ["copy", "hardlink"])
def test_report_exits_2_on_a_swapped_archive_even_with_allow_missing(tree, capsys, how):
    """A copy, or a hard link (read once for both names: the id is checked per name), of the
    Q = 20 archive under the name of another case is never drawn or tabled."""
    studies, out = tree
    fig7 = load_study(str(studies / "fig7.toml"))
    cases = [c for c in C.expand_study(fig7) if c.technique == "general"]
    victim = cases[0].path(out)
    if how == "copy":
        shutil.copyfile(cases[1].path(out), victim)
    else:
        victim.unlink()
        os.link(cases[1].path(out), victim)
    capsys.readouterr()
    for allow in (False, True):
        assert build_report(out, allow_missing=allow, studies_dir=studies) == 2
        err = capsys.readouterr().err
        assert cases[0].case_id in err and cases[1].case_id in err and "mismatch" in err
        assert str(victim) in err  # the file is named
    assert not (out / "report.md").exists()
