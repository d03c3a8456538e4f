"""Rows of a Rerun recording for comparing two recordings (tests/test_live.py,
tests/test_rerun_view.py): pytest puts tests/ on sys.path."""

from pathlib import Path


def rrd_rows(path: Path) -> list:
    """Every row of a recording but its row id, as (entity, timelines and values), sorted."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == "/__properties":
            continue
        for r in chunk.to_record_batch().to_pylist():
            r.pop("rerun.controls.RowId", None)
            rows.append((chunk.entity_path, repr(sorted(r.items()))))
    return sorted(rows)
