"""report never serves an archive that is not the case its name says (pipeline/cases.py)."""
import shutil

from pipeline import runner as R
from pipeline.config import load_study
from pipeline.report import build_report


def test_report_exits_2_on_a_swapped_archive_even_with_allow_missing(tree, capsys):
    studies, out = tree
    fig7 = load_study(str(studies / "fig7.toml"))
    cases = [c for c in R.expand_study(fig7) if c.technique == "general"]
    shutil.copyfile(cases[1].path(out), cases[0].path(out))
    capsys.readouterr()
    for allow in (False, True):
        assert build_report(out, allow_missing=allow, studies_dir=studies) == 2
        err = capsys.readouterr().err
        assert cases[0].case_id in err and cases[1].case_id in err and "mismatch" in err
    assert not (out / "report.md").exists()
