"""``semloc evaluate``: score methods on a dataset and write the report."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from semloc.data.synthtown import save_contact_sheets
from semloc.data.table import GeoImageTable
from semloc.reporting.report import write_report
from semloc.retrieval.evaluation import evaluate_methods


def evaluate_and_report(
    data: Path, methods: Sequence[str], out: Path, split: str | None = None
) -> Path:
    """Evaluate ``methods`` on the dataset at ``data`` and write the report into ``out``."""
    table = GeoImageTable.load(data)
    results = evaluate_methods(table, methods, split=split)
    title = f"semloc evaluation of {data}" + (f" ({split} split)" if split else "")
    images = {}
    if table.has_labels():
        images = {p.stem: p for p in save_contact_sheets(table, out / "contact_sheets")}
    return write_report(results, out, title=title, images=images)
