"""The report of a multi-seed pipeline run: every figure as mean ± std over the seeds.

Each seed's own report (``seed-<s>/report.{md,json}``) is written by its ``report``
stage; this gathers them. ``report.json`` keeps the single-run schema with every number
replaced by ``{"mean", "std", "per_seed"}``: ``{"split": "test", "seeds": [...],
"w_selected": [W per seed], "methods": {name: {"recall@n": {"1": {...}, ...},
"top1_recall@d": {...}}}, "per_condition": {...}, "gains": {...}, "hybrids": {...}}``.
A gain is the mean over seeds of the points the hybrid gains over the method that is
better on average, with a paired bootstrap 95 % interval over each seed's test queries.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from semloc.data.table import GeoImageTable
from semloc.io import write_json_atomic, write_text_atomic
from semloc.reporting.pipeline_report import (
    add_intervals,
    gains_markdown,
    headline_outcomes,
    hybrid_gains,
    panel_masks,
)
from semloc.reporting.spread import aggregate_summaries, format_spread
from semloc.retrieval.search import load_results

COLUMNS = (("recall@n", "1"), ("recall@n", "5"), ("recall@n", "10"), ("top1_recall@d", "25"))


def _means(methods: Mapping[str, Mapping]) -> dict:
    """The ``mean`` of every spread entry, in the single-run summary's shape."""
    return {
        m: {group: {k: v["mean"] for k, v in entries.items()} for group, entries in g.items()}
        for m, g in methods.items()
    }


def _table(methods: Mapping[str, Mapping]) -> list[str]:
    header = ["R@1", "R@5", "R@10", "Top-1 recall@25m"]
    lines = ["| method | " + " | ".join(header) + " |", "|---" * (1 + len(header)) + "|"]
    for name, groups in methods.items():
        cells = [format_spread(groups.get(g, {}).get(k)) for g, k in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def write_seeds_report(
    cfg: Mapping, per_seed: Mapping[int, Mapping[str, Mapping]], out: Path
) -> Path:
    """Write ``out/report.{json,md}`` from the per-seed runs (``{seed: {stage: outputs}}``,
    each with its report in ``out/seed-<s>/``); returns the path of ``report.md``."""
    seeds = list(per_seed)
    reports = {
        s: json.loads((Path(o["report"]["report"]).parent / "report.json").read_text())
        for s, o in per_seed.items()
    }
    summary = aggregate_summaries(reports)
    hybrids = {
        name: {
            "inputs": h["inputs"],
            "rule": h["rule"],
            "w": [reports[s]["hybrids"][name]["w"] for s in seeds],
        }
        for name, h in reports[seeds[0]]["hybrids"].items()
    }
    panels = {"all": _means(summary["methods"])} | {
        cond: _means(entry["methods"]) for cond, entry in summary["per_condition"].items()
    }
    gains = {
        name: {panel: hybrid_gains(methods, name, h["inputs"]) for panel, methods in panels.items()}
        for name, h in hybrids.items()
    }
    outcomes, masks = [], []
    radius = cfg["evaluation"]["radius_m"]
    for outputs in per_seed.values():
        table = GeoImageTable.load(outputs["masks"]["table"])
        database, queries = table.database_and_queries("test")
        ranked = load_results(Path(outputs["search"]["results"]) / "test")
        outcomes.append(headline_outcomes(ranked, queries, database, radius))
        masks.append(panel_masks(queries))
    add_intervals(gains, outcomes, masks)
    primary = "hybrid_dl" if "hybrid_dl" in hybrids else next(iter(hybrids), None)
    report = {
        "split": "test",
        "seeds": seeds,
        "w_selected": None if primary is None else hybrids[primary]["w"],
        **summary,
        "gains": gains,
        "hybrids": hybrids,
        "per_seed_reports": {str(s): f"seed-{s}/report.md" for s in seeds},
    }
    write_json_atomic(out / "report.json", report)
    lines = [
        f"# semloc pipeline report, {len(seeds)} training seeds",
        "",
        f"Test split; mean ± standard deviation over seeds {seeds} (per-seed values in "
        "report.json). Each seed trains every learnt stage (segmentation teacher and "
        "student, LD and SD NetVLAD, FusionNet) with `seed_everything` = the seed; the "
        "dataset and its split are the same for every seed.",
        "",
        *(
            f"- {name}: W chosen on val per seed: {', '.join(f'{w:g}' for w in h['w'])}"
            for name, h in hybrids.items()
        ),
        "",
        "## All test queries",
        "",
        *_table(summary["methods"]),
    ]
    for cond, entry in summary["per_condition"].items():
        lines += ["", f"## {cond}", "", *_table(entry["methods"])]
    lines += ["", gains_markdown(gains, "Gains of the hybrids (points, mean over seeds)"), ""]
    lines += ["## Per-seed reports", ""]
    lines += [f"- seed {s}: [{p}]({p})" for s, p in report["per_seed_reports"].items()]
    md = out / "report.md"
    write_text_atomic(md, "\n".join(lines) + "\n")
    return md
