"""Stage chaining with cached artifacts: it holds no logic of its own (DESIGN.md).

``run_demo`` = SynthTown generation (skipped when the folder already holds the same
preset and seed, so an interrupted demo resumes) → baseline evaluation → report.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from semloc.data.synthtown import generate, save_contact_sheets
from semloc.data.table import GeoImageTable
from semloc.evaluation import evaluate_methods
from semloc.report import write_report

DEMO_METHODS = ("thumbnail", "sd_handcrafted_gt")
CONFIG_ECHO = "synthtown.json"


def synthtown_cached(out: Path, preset: str, seed: int) -> GeoImageTable:
    """The SynthTown dataset in ``out``, generated only if absent or made with other settings."""
    echo = out / CONFIG_ECHO
    if echo.is_file() and (out / "manifest.csv").is_file():
        cfg = json.loads(echo.read_text())
        if cfg.get("preset") == preset and cfg.get("seed") == seed:
            return GeoImageTable.load(out)
    return generate(preset, out, seed=seed)


def evaluate_and_report(
    data: Path, methods: Sequence[str], out: Path, split: str | None = None
) -> Path:
    """Evaluate ``methods`` on the dataset at ``data`` and write the report into ``out``."""
    table = GeoImageTable.load(data)
    results = evaluate_methods(table, methods, split=split)
    images = {}
    if (table.df["label_path"] != "").all():
        images = {p.stem: p for p in save_contact_sheets(table, out / "contact_sheets")}
    title = f"semloc evaluation of {data}" + (f" ({split} split)" if split else "")
    return write_report(results, out, title=title, images=images)


def run_demo(out: Path, preset: str = "small", seed: int = 0) -> Path:
    """The end-to-end demo job; returns the path of the Markdown report."""
    data = out / f"synthtown-{preset}-seed{seed}"
    synthtown_cached(data, preset, seed)
    return evaluate_and_report(data, DEMO_METHODS, out / "report")
