"""The code cites only files in the repository: every "docs/design.md section N" (or
"sections N-M") points at a section that exists, and no citation of the old design file or
of issue numbers is left."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _sources():
    for d in ("pipeline", "tests"):
        for p in (ROOT / d).rglob("*"):
            if p.suffix in (".py", ".toml") and p.is_file() and p.name != "test_docs.py":
                yield p
    yield ROOT / "README.md"
    yield ROOT / "pyproject.toml"
    yield from (ROOT / "docs").glob("*.md")


def test_every_design_citation_resolves():
    design = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    sections = {int(m) for m in re.findall(r"^## (\d+)\. ", design, flags=re.M)}
    assert sections >= {1, 2, 3, 4, 5}
    cited = 0
    for p in _sources():
        text = p.read_text(encoding="utf-8")
        for m in re.finditer(r"docs/design\.md sections? (\d+)(?:-(\d+))?", text):
            lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
            missing = set(range(lo, hi + 1)) - sections
            assert not missing, f"{p.relative_to(ROOT)} cites docs/design.md section {missing}"
            cited += 1
    assert cited >= 20


def test_no_citation_of_files_or_issues_outside_the_repository():
    for p in _sources():
        text = p.read_text(encoding="utf-8")
        assert "DESIGN.md" not in text, p
        assert not re.search(r"\bissue \d", text, flags=re.I), p
