"""The end-to-end pipeline (``semloc pipeline``) and the baseline evaluation report.

:func:`run_pipeline` chains the stages of :mod:`semloc.pipeline.stages` with cached
artifacts (:mod:`semloc.pipeline.cache`); it holds no method logic of its own
(DESIGN.md). :func:`evaluate_and_report` scores the non-learnt baselines of a dataset.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from semloc.data.synthtown import save_contact_sheets
from semloc.data.table import GeoImageTable
from semloc.evaluation import evaluate_methods
from semloc.pipeline.runner import run_pipeline
from semloc.report import write_report

__all__ = ["evaluate_and_report", "run_pipeline"]


def evaluate_and_report(
    data: Path, methods: Sequence[str], out: Path, split: str | None = None
) -> Path:
    """Evaluate ``methods`` on the dataset at ``data`` and write the report into ``out``."""
    table = GeoImageTable.load(data)
    results = evaluate_methods(table, methods, split=split)
    title = f"semloc evaluation of {data}" + (f" ({split} split)" if split else "")
    images = {}
    if (table.df["label_path"] != "").all():
        images = {p.stem: p for p in save_contact_sheets(table, out / "contact_sheets")}
    return write_report(results, out, title=title, images=images)
