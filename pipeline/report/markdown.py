"""``<out>/report.md``: every figure embedded, the energy table, the paper's claims vs ours,
what is missing, and the provenance (package version, git commit, date) of each archive."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

from pipeline.store import safeio
from pipeline.store.provenance import package_version


def relative(p: Path, root: Path) -> str:
    """``p`` relative to ``root`` (the report's folder), as a Markdown link target."""
    return os.path.relpath(p, root).replace(os.sep, "/")


def cell(x) -> str:
    """``x`` as one Markdown table cell or list item: ``|`` escaped, newlines as spaces."""
    return str(x).replace("|", "\\|").replace("\n", " ")


def _identity(path: Path):
    """(device, inode): a case hard-linked into several study folders is one archive."""
    try:
        st = os.stat(path)
        return (st.st_dev, st.st_ino)
    except OSError:
        return Path(path).resolve()


def _provenance_rows(store, rate, root: Path) -> list[str]:
    """One Markdown row per distinct archive read (studies sharing a file are listed)."""
    seen: dict = {}
    for study, path, arch in store.all_archives():
        key = _identity(path)
        if key in seen:
            if study not in seen[key]["studies"]:
                seen[key]["studies"].append(study)
            continue
        case = arch.case
        q = case.get("Q_mbit")
        q = f"{q[0]:g}" if isinstance(q, list) and q else "-"
        seen[key] = {
            "studies": [study],
            "technique": case.get("technique", "?"),
            "Q": q,
            "id": case.get("case_id", "?"),
            "prov": arch.provenance,
            "path": path,
        }
    if rate is not None and _identity(rate.path) not in seen:
        seen[_identity(rate.path)] = {
            "studies": ["fig2"],
            "technique": "rate_curve",
            "Q": "-",
            "id": "-",
            "prov": rate.provenance,
            "path": rate.path,
        }
    rows = []
    for r in seen.values():
        p = r["prov"] or {}
        rows.append(
            "| "
            + " | ".join(
                cell(x)
                for x in (
                    ", ".join(r["studies"]),
                    r["technique"],
                    r["Q"],
                    r["id"],
                    p.get("package_version", "(none recorded)"),
                    p.get("git_commit") or "-",
                    p.get("utc_start", "-"),
                    f"`{relative(r['path'], root)}`",
                )
            )
            + " |"
        )
    return rows


def write_report_md(
    out: Path,
    drawn: dict,
    sources: dict,
    captions: dict,
    table_md: Path,
    table_csv: Path,
    claims: list,
    notes: list[str],
    missing: list,
    store,
    rate,
    elapsed_s: float,
    hollow: dict | None = None,
    sections: list[str] | None = None,
) -> Path:
    """Write ``<out>/report.md`` and return its path.  ``drawn``: figure name -> [png, pdf];
    ``sources``: figure -> study it was drawn from; ``elapsed_s``: time to read and draw [s];
    ``hollow``: figure -> lines naming the cases drawn hollow in it (not converged, solver
    stopped, infeasible), listed under the figure; ``notes``: every such case; ``sections``:
    more Markdown lines, placed after the claims and before the provenance: the section
    on the discretization N (pipeline/report/discretization.py), then the verification
    sections (pipeline/report/verification.py), then the random-deployment studies
    (pipeline/report/deployment_savings.py)."""
    out = Path(out)
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    L = [
        '# Reproduction report: Cho & Choi, "IRS-Aided Energy Efficient UAV Communication"',
        "",
        f"Generated {now} by `python -m pipeline report` (pipeline {package_version()}) from "
        f"the archives under `{out}` only: {store.n_read} archive files read, figures drawn "
        f"in {elapsed_s:.1f} s. No solver was run.",
        "",
    ]
    if missing:
        L += [
            "## Missing",
            "",
            "Drawn with `--allow-missing`: these are not in the figures, tables or claims.",
            "",
        ]
        L += [f"- {cell(m.line())}" for m in missing] + [""]
    L += ["## Figures", ""]
    order = [f"fig{i}" for i in range(1, 8)] + ["convergence"]
    for f in order:
        title = f"Fig. {f[3:]}" if f.startswith("fig") else "Convergence"
        L.append(f"### {title}")
        L.append("")
        paths = drawn.get(f) or []
        src = sources.get(f, "?")
        if not paths:
            L += [f"*Not drawn: no archived data (study `{src}`).*", ""]
            continue
        png = next(p for p in paths if p.suffix == ".png")
        pdf = next((p for p in paths if p.suffix == ".pdf"), None)
        L.append(f"![{title}]({relative(png, out)})")
        L.append("")
        extra = f" [PDF]({relative(pdf, out)})." if pdf else ""
        L += [f"{title}: {captions.get(f, '')} Data: study `{src}`.{extra}", ""]
        if hollow is not None and hollow.get(f):
            L += ["Drawn hollow (the result did not converge to a feasible result):", ""]
            L += [f"- {cell(x)}" for x in hollow[f]] + [""]
    L += [
        "## Energy table",
        "",
        "E_tot [J] (iterations: the archived SCA iterates, extrapolated points included) per "
        "technique and per-UE data constraint Q. Full precision, with feasibility, outcome and "
        f"case ids: [{relative(table_csv, out)}]({relative(table_csv, out)}).",
        "",
        table_md.read_text(encoding="utf-8"),
        "",
    ]
    L += [
        "## The paper's claims vs ours",
        "",
        "Computed from the archives by `pipeline/report/claims.py`; thresholds are fixed there "
        "in advance, with their reasons, and are not tuned to the data.",
        "",
        "| Figure | The paper says | Ours | Verdict |",
        "|---|---|---|---|",
    ]
    L += [f"| {c.figure} | {cell(c.paper)} | {cell(c.ours)} | **{c.verdict}** |" for c in claims]
    L.append("")
    if notes:
        L += ["Cases that did not converge to a feasible result (pipeline/study/outcomes.py):", ""]
        L += [f"- {cell(n)}" for n in notes] + [""]
    L += list(sections or [])
    L += [
        "## Provenance",
        "",
        "Each archive's `provenance` metadata record (docs/design.md section 3).",
        "",
        "| Studies | Technique | Q [Mbit] | Case id | Package version | Git commit "
        "| Run started (UTC) | Archive |",
        "|---|---|---:|---|---|---|---|---|",
    ]
    L += _provenance_rows(store, rate, out)
    L.append("")
    path = out / "report.md"
    safeio.atomic_write_text(path, "\n".join(L), root=out)
    return path
