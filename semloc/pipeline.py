"""Stage chaining with cached artifacts: it holds no logic of its own (DESIGN.md).

``run_demo`` = SynthTown generation (which renders only missing frames when the
folder already holds the same preset and seed, so an interrupted demo resumes) → the
two non-learnt baselines and their decision-level hybrid (W chosen on val) on the
test split → report.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from semloc.data.synthtown import generate, save_contact_sheets
from semloc.data.table import GeoImageTable
from semloc.evaluation import evaluate_hybrid, evaluate_methods
from semloc.hybrid import plot_w_ablation
from semloc.report import write_report

DEMO_METHODS = ("thumbnail", "sd_handcrafted_gt")


def _contact_sheets(table: GeoImageTable, out: Path) -> dict[str, Path]:
    if not (table.df["label_path"] != "").all():
        return {}
    return {p.stem: p for p in save_contact_sheets(table, out / "contact_sheets")}


def evaluate_and_report(
    data: Path, methods: Sequence[str], out: Path, split: str | None = None
) -> Path:
    """Evaluate ``methods`` on the dataset at ``data`` and write the report into ``out``."""
    table = GeoImageTable.load(data)
    results = evaluate_methods(table, methods, split=split)
    title = f"semloc evaluation of {data}" + (f" ({split} split)" if split else "")
    return write_report(results, out, title=title, images=_contact_sheets(table, out))


def hybrid_report(data: Path, ld_method: str, sd_method: str, out: Path) -> Path:
    """LD, SD and Hybrid-VL_DL on the test split (W from val), with the W-ablation plot."""
    table = GeoImageTable.load(data)
    results, w, curve = evaluate_hybrid(table, ld_method, sd_method)
    ablation = out / "w_ablation_val.png"
    plot_w_ablation(curve, ablation, chosen_w=w)
    notes = [
        f"Test split. hybrid_dl fuses {sd_method} (SD) and {ld_method} (LD) with Eq. 3.6; "
        f"W = {w:g} was chosen on the validation split (Recall@1), never on test.",
    ]
    images = {"w_ablation_val": ablation, **_contact_sheets(table, out)}
    title = f"semloc demo on {data.name}: baselines and their decision-level hybrid"
    return write_report(results, out, title=title, images=images, notes=notes)


def run_demo(out: Path, preset: str = "small", seed: int = 0) -> Path:
    """The end-to-end demo job; returns the path of the Markdown report."""
    data = out / f"synthtown-{preset}-seed{seed}"
    generate(preset, data, seed=seed, progress=False)  # renders only missing frames
    return hybrid_report(data, *DEMO_METHODS, out / "report")
