"""The report of a pipeline run of several seeds or split variants: every figure as
mean ± std over the runs.

Each run's own report (``seed-<s>/``, ``variant-<v>/`` or ``variant-<v>/seed-<s>/``
``report.{md,json}``) is written by its ``report`` stage; this gathers them.
``report.json`` keeps the single-run schema with every number replaced by ``{"mean",
"std", "per_seed"}`` (``per_seed``: one value per run, in the order of ``runs``):
``{"split": "test", "seeds": [...], "runs": [...], "w_selected": [W per run], "methods":
{name: {"recall@n": {"1": {...}, ...}, "top1_recall@d": {...}}}, "per_condition": {...},
"gains": {...}, "hybrids": {...}}``, plus ``variants`` (each variant's own means) when the
runs are split variants. A gain is the mean over runs of the points the hybrid gains over
the method that is better on average, with a paired bootstrap 95 % interval over each
run's test queries (one stratum per run).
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

COLUMNS = (
    ("recall@n", "1"),
    ("recall@n", "5"),
    ("recall@n", "10"),
    ("top1_recall@d", "5"),
    ("top1_recall@d", "25"),
)


def _means(methods: Mapping[str, Mapping]) -> dict:
    """The ``mean`` of every spread entry, in the single-run summary's shape."""
    return {
        m: {group: {k: v["mean"] for k, v in entries.items()} for group, entries in g.items()}
        for m, g in methods.items()
    }


def _table(methods: Mapping[str, Mapping]) -> list[str]:
    header = ["R@1", "R@5", "R@10", "Top-1 recall@5m", "Top-1 recall@25m"]
    lines = ["| method | " + " | ".join(header) + " |", "|---" * (1 + len(header)) + "|"]
    for name, groups in methods.items():
        cells = [format_spread(groups.get(g, {}).get(k)) for g, k in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _variant_means(reports: Mapping[str, Mapping], variants: list[int]) -> list[dict]:
    """Per split variant: its runs and every method's metrics as mean ± std over them."""
    out = []
    for v in variants:
        mine = {label: r for label, r in reports.items() if label.startswith(f"variant-{v}")}
        out.append({"variant": v, "runs": list(mine), **aggregate_summaries(mine)})
    return out


def runs_report(
    cfg: Mapping, per_run: Mapping[str, Mapping[str, Mapping]], variants: list[int] | None = None
) -> dict:
    """The ``report.json`` of several runs of the per-seed stages (``{run folder: {stage:
    outputs}}``, each run's own report in ``<out>/<run folder>/``: ``seed-<s>``, or
    ``variant-<v>[/seed-<s>]`` with split ``variants``). Every number is mean ± std over
    all runs; the gains' intervals come from every run's test queries. With variants it
    also has ``variants: [{"variant", "runs", "methods", ...}]``."""
    labels, seeds = list(per_run), list(cfg["seeds"])
    reports = {
        label: json.loads((Path(o["report"]["report"]).parent / "report.json").read_text())
        for label, o in per_run.items()
    }
    summary = aggregate_summaries(reports)
    hybrids = {
        name: {
            "inputs": h["inputs"],
            "rule": h["rule"],
            "w": [reports[label]["hybrids"][name]["w"] for label in labels],
        }
        for name, h in reports[labels[0]]["hybrids"].items()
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
    for outputs in per_run.values():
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
        "runs": labels,
        "w_selected": None if primary is None else hybrids[primary]["w"],
        **summary,
        "gains": gains,
        "hybrids": hybrids,
        "per_run_reports": {label: f"{label}/report.md" for label in labels},
    }
    if variants is not None:
        report["variants"] = _variant_means(reports, variants)
    return report


def runs_markdown(report: Mapping, variants: list[int] | None = None) -> str:
    """The ``report.md`` of :func:`runs_report`'s ``report``."""
    labels, hybrids = report["runs"], report["hybrids"]
    what = f"{len(labels)} runs" + (f" (split variants {variants})" if variants else "")
    lines = [
        f"# semloc pipeline report, {what}",
        "",
        f"Test split; mean ± standard deviation over the runs {labels} (per-run values in "
        "report.json, in this order). Each run trains every learnt stage (segmentation "
        "teacher and student, LD and SD NetVLAD, FusionNet) with `seed_everything` = its "
        "seed; "
        + (
            "each split variant cuts its own geographic split of the same dataset."
            if variants
            else "the dataset and its split are the same for every seed."
        ),
        "",
        *(
            f"- {name}: W chosen on val per run: {', '.join(f'{w:g}' for w in h['w'])}"
            for name, h in hybrids.items()
        ),
        "",
        "## All test queries",
        "",
        *_table(report["methods"]),
        "",
        gains_markdown(report["gains"], "Gains of the hybrids (points, mean over runs)"),
    ]
    for entry in report.get("variants", []):
        lines += ["", f"## Split variant {entry['variant']} (all its test queries)", ""]
        lines += _table(entry["methods"])
    for cond, entry in report["per_condition"].items():
        lines += ["", f"## {cond}", "", *_table(entry["methods"])]
    title = "Gains per condition (points, mean over runs)"
    lines += ["", gains_markdown(report["gains"], title, conditions=True), ""]
    lines += ["## Per-run reports", ""]
    lines += [f"- {label}: [{p}]({p})" for label, p in report["per_run_reports"].items()]
    return "\n".join(lines) + "\n"


def write_runs_report(
    cfg: Mapping,
    per_run: Mapping[str, Mapping[str, Mapping]],
    out: Path,
    variants: list[int] | None = None,
) -> Path:
    """Write ``out/report.{json,md}`` of several runs (:func:`runs_report`); returns the
    path of ``report.md``."""
    report = runs_report(cfg, per_run, variants)
    write_json_atomic(out / "report.json", report)
    md = out / "report.md"
    write_text_atomic(md, runs_markdown(report, variants))
    return md
