"""The pipeline's stages, in order; each reads the outputs of earlier ones and returns its own.

data → split (every traversal, split along the route) → teacher (segmentation
pretrained on the labelled source) → pseudo_labels (teacher masks of the traversals of
``segmentation.query_traversals``, best ones selected and removed from their own
traversals' queries, Section 3.2; optionally joined by the horizon-adjusted source set;
the localization table: what is left, restricted to the queries of
``data.query_traversals``) → retrain (DeepLabV3+ Retrained-1, or Retrained-2) → masks
(retrained masks of every image) → ld_netvlad, sd_netvlad (Section 3.4) → stores
(descriptors of every image) → fusion (Hybrid-VL_FL, Section 3.5.2) → search (every
method's top lists on val and test; W of each Eq. 3.6 hybrid chosen on val) → report.
With ``segmentation.reuse`` there is no teacher and no retrain, pseudo_labels picks
nothing and masks segments with the reused checkpoint (:func:`stages_for`).

A stage holds no method logic: it calls the library function or the ``semloc fit``
config that does the work (docs/architecture.md). ``data`` and ``split`` are shared by
every training seed; the other stages run once per seed (:data:`SHARED_STAGES`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic
from semloc.pipeline.config import THESIS_QUERY_COUNTS
from semloc.pipeline.fit_stages import check_section, fit

Outputs = dict[str, Any]


@dataclass
class Context:
    """What a running stage sees: the config, its folder and the finished stages' outputs."""

    cfg: dict
    out: Path
    folder: Path
    outputs: dict[str, Outputs]
    progress: bool = True
    seed: int = 0

    def fit(self, section: dict, overrides: dict, folder: Path | None = None) -> str:
        """``semloc fit`` of a training section in this stage's folder (or ``folder``),
        seeded with the run's training seed (``seed_everything``); returns the best
        checkpoint."""
        seeded = {**overrides, "seed_everything": self.seed}
        return str(fit(section, folder or self.folder, seeded))

    def localization(self) -> str:
        """The table that every localization stage reads (picks of the pseudo-labels removed,
        queries of ``data.query_traversals`` only)."""
        return self.outputs["pseudo_labels"]["localization"]


@dataclass(frozen=True)
class Stage:
    """A named step: the stages it reads, the config it depends on, and what it does."""

    name: str
    inputs: tuple[str, ...]
    settings: Callable[[dict], Any]
    run: Callable[[Context], Outputs]


def _data(ctx: Context) -> Outputs:
    data = ctx.cfg["data"]
    if data["synthtown"] is not None:
        from semloc.data.synthtown import generate

        root = ctx.folder / f"synthtown-{data['synthtown']}-seed{data['seed']}"
        generate(data["synthtown"], root, seed=data["seed"], progress=ctx.progress)
        return {"root": str(root), "format": None}
    from semloc.data.readers import read_dataset

    read_dataset(data["path"], format=data["format"])  # validates before any training
    return {"root": data["path"], "format": data["format"]}


def _split(ctx: Context) -> Outputs:
    """Every traversal, split: the pseudo labels may come from other traversals than the
    evaluated ones (thesis Section 3.2), so ``data.query_traversals`` only restricts the
    localization table (:func:`_localization_table`). Both traversal lists are checked
    here, before any training."""
    from semloc.data.readers import read_dataset
    from semloc.data.splits import assign_geographic_splits, split_summary

    data, source = ctx.cfg["data"], ctx.outputs["data"]
    table = read_dataset(source["root"], format=source["format"])
    _traversals("data.query_traversals", data["query_traversals"], table)
    _query_traversals(ctx, table)
    _relabel_traversals(ctx, table)
    if data["resplit"] or table.needs_split:
        table = assign_geographic_splits(
            table, gap_m=data["split_gap_m"], variant=data["split_variant"], by=data["split_by"]
        )
    table = table.with_absolute_paths(ctx.folder)
    table.save(ctx.folder / "manifest.csv")
    summary: dict[str, Any] = dict(split_summary(table))
    if data["thesis_counts"] is not None:
        summary["thesis_queries"] = _thesis_queries(table, data["thesis_counts"])
    write_json_atomic(ctx.folder / "split_summary.json", summary)
    _print_counts(summary)
    return {"table": str(ctx.folder)}


def check_k_against_the_map(cfg: dict, split: Outputs) -> None:
    """``evaluation.k`` at most the test split's database (the map the report scores), so
    that no list is silently shorter than asked; checked once the split exists, before any
    training. (The val split's lists, which W is chosen on, are cut to its own map.)"""
    k = cfg["evaluation"]["k"]
    database, _ = GeoImageTable.load(split["table"]).database_and_queries("test")
    if k > len(database):
        raise SemlocInputError(
            f"evaluation.k: {k} is more than the {len(database)} database images of the test "
            f"split; expected at most {len(database)}"
        )


def _thesis_queries(table: GeoImageTable, dataset: str) -> dict[str, Any]:
    """The thesis's published query counts per split (Section 4.2) beside semloc's, of the
    traversal the thesis evaluated; semloc's are counted before the pseudo_labels stage
    removes its picks."""
    traversal, published = THESIS_QUERY_COUNTS[dataset]
    queries = (table.column("role") == "query") & (table.column("traversal") == traversal)
    split = table.column("split")
    semloc = {name: int((queries & (split == name)).sum()) for name in published}
    return {"dataset": dataset, "traversal": traversal, "thesis": published, "semloc": semloc}


def _print_counts(summary: dict[str, Any]) -> None:
    """The split's counts, and the thesis's query counts beside semloc's, on stderr."""
    console = Console(stderr=True)
    counts = Table("split", "database", "query", title="split_summary.json")
    for name, roles in summary.items():
        if name != "thesis_queries":
            counts.add_row(name, str(roles.get("database", 0)), str(roles.get("query", 0)))
    console.print(counts)
    if "thesis_queries" in summary:
        thesis = summary["thesis_queries"]
        title = f"{thesis['traversal']} queries: the thesis's ({thesis['dataset']}) and semloc's"
        both = Table("split", "thesis", "semloc", title=title)
        for name, n in thesis["thesis"].items():
            both.add_row(name, str(n), str(thesis["semloc"][name]))
        console.print(both)


def _source_folder(ctx: Context) -> str:
    seg = ctx.cfg["segmentation"]
    return seg["source_path"] or str(Path(ctx.outputs["data"]["root"]) / seg["source"])


def _teacher(ctx: Context) -> Outputs:
    section = ctx.cfg["segmentation"]["teacher"]
    overrides = {"data": {"root": _source_folder(ctx), "generate": None}}
    return {"ckpt": ctx.fit(section, overrides)}


def _traversals(field: str, chosen: list[str] | None, table: GeoImageTable) -> list[str]:
    """``chosen`` (every query traversal of ``table`` when None), each a query traversal
    of ``table``; else a one-line error naming the config ``field``."""
    available = table.query_traversals()
    unknown = sorted(set(chosen or ()) - set(available))
    if unknown:
        raise SemlocInputError(
            f"{field}: {', '.join(unknown)} not among the query traversals of "
            f"{table.source} ({', '.join(available)})"
        )
    return list(chosen or available)


def _query_traversals(ctx: Context, table: GeoImageTable) -> list[str]:
    """The traversals to pseudo-label: ``segmentation.query_traversals``, default every
    query traversal (the thesis took the daytime ones, Section 3.2)."""
    chosen = ctx.cfg["segmentation"]["query_traversals"]
    return _traversals("segmentation.query_traversals", chosen, table)


def _relabel_traversals(ctx: Context, table: GeoImageTable) -> list[str]:
    """The traversals a later round's student pseudo-labels:
    ``segmentation.relabel_traversals``, default the first round's. The first teacher is
    trusted only where it was measured good (the daytime traversals); a student trained
    with the ``conditions`` augmentation can label the others, which is what adapts the
    next student to them."""
    chosen = ctx.cfg["segmentation"]["relabel_traversals"]
    if chosen is None:
        return _query_traversals(ctx, table)
    return _traversals("segmentation.relabel_traversals", chosen, table)


def _localization_table(ctx: Context, table: GeoImageTable) -> str:
    """``table`` with the queries of ``data.query_traversals`` only (all when None), saved
    in this stage's ``localization/``: the table every later stage reads. Restricted after
    the pseudo-label picks are removed, each from its own traversal's queries, as the
    thesis excluded them (Section 3.2)."""
    chosen = ctx.cfg["data"]["query_traversals"]
    if chosen:
        table = table.restrict_queries(chosen)
    folder = ctx.folder / "localization"
    table.save(folder / "manifest.csv")
    return str(folder)


def _pseudo_labels(ctx: Context) -> Outputs:
    from semloc.weak import (
        adjust_dataset,
        build_retrain2,
        predict_masks,
        table_horizon,
    )

    seg = ctx.cfg["segmentation"]
    table = GeoImageTable.load(ctx.outputs["split"]["table"])
    predicted, selected = ctx.folder / "predicted", ctx.folder / "selected"
    traversals = _query_traversals(ctx, table)
    predict_masks(
        ctx.outputs["teacher"]["ckpt"],
        table,
        predicted,
        traversals=traversals,
        image_size=seg["image_size"],
        progress=ctx.progress,
        scales=seg["label_scales"],
    )
    localization = _localization_table(ctx, _select(ctx, predicted, selected, traversals))
    # the target's horizon, from the teacher's masks of its images (no target ground truth)
    target = table_horizon(GeoImageTable.load(predicted), max_images=200)
    if seg["adjust_localization_horizon"]:
        localization = _adjusted_localization(ctx, localization, target)
    if not seg["horizon_adjusted_source"]:
        return {"training": str(selected), "localization": localization}
    # Retrained-2: add the labelled source, its horizon moved to the target's level
    adjusted = ctx.folder / "adjusted_source"
    adjust_dataset(_source_folder(ctx), target, adjusted, progress=ctx.progress)
    build_retrain2(selected, adjusted, ctx.folder / "retrain2", seed=ctx.seed)
    return {"training": str(ctx.folder / "retrain2"), "localization": localization}


def _adjusted_localization(ctx: Context, localization: str, level: float) -> str:
    """The localization images (and their label maps, when every row has one) moved from
    their horizon ``level`` to the labelled source's, as the thesis did on RobotCar (Fig.
    4.4): the segmenter then sees the scene layout it learnt on the source, and LD and SD
    both read these copies. Written once into ``localization_adjusted/``."""
    from semloc.data.readers import read_dataset
    from semloc.weak import adjust_dataset, table_horizon

    source = table_horizon(read_dataset(_source_folder(ctx)), max_images=200)
    folder = ctx.folder / "localization_adjusted"
    adjusted = adjust_dataset(
        localization, source, folder, source_horizon=level, progress=ctx.progress
    )
    # absolute paths, as every localization table has: stores and masks match rows by path
    adjusted.with_absolute_paths(folder).save(folder / "manifest.csv")
    return str(folder)


def _select(ctx: Context, predicted: Path, selected: Path, traversals: list[str]) -> GeoImageTable:
    """Pseudo labels from the predicted masks: the thesis's confident images, or the
    class-balanced confident pixels of the train/val images (``selection``); returns the
    table without the picked images."""
    from semloc.weak import select_class_balanced, select_pseudo_labels

    seg = ctx.cfg["segmentation"]
    if seg["selection"] == "class_balanced":
        _, rest = select_class_balanced(
            predicted,
            selected,
            keep_fraction=seg["keep_fraction"],
            traversals=traversals,
            seed=ctx.seed,
        )
    else:
        _, rest = select_pseudo_labels(
            predicted,
            selected,
            per_traversal=seg["per_traversal"],
            min_coverage=seg["min_classes"],
            traversals=traversals,
            seed=ctx.seed,
        )
    return rest


def table_overrides(root: str, **extra: Any) -> dict[str, Any]:
    """``data`` overrides that make a fit read a table the pipeline wrote, as it is: its
    manifest (no reader format), its split (no resplit), all of its rows."""
    return {
        "root": root,
        "format": None,
        "generate": None,
        "resplit": False,
        "query_traversals": None,
        **extra,
    }


def _retrain(ctx: Context) -> Outputs:
    """Retrained-1/-2 (thesis Section 3.2); with ``rounds`` > 1, each new student
    re-labels the target images (:func:`_relabel`) and the next one trains on its pseudo
    labels."""
    seg = ctx.cfg["segmentation"]
    training, labeller = ctx.outputs["pseudo_labels"]["training"], ctx.outputs["teacher"]["ckpt"]
    for round_ in range(seg["rounds"]):
        folder = ctx.folder if seg["rounds"] == 1 else ctx.folder / f"round-{round_}"
        if round_ > 0:
            training = _relabel(ctx, labeller, folder)
        overrides: dict[str, Any] = {"data": table_overrides(training)}
        if seg["init_from_teacher"]:
            overrides["model"] = {"init_args": {"init_checkpoint": labeller}}
        labeller = ctx.fit(seg["retrain"], overrides, folder)
    return {"ckpt": labeller}


def _relabel(ctx: Context, labeller: str, folder: Path) -> str:
    """A later round's training set: ``labeller`` (the last student) predicts the
    train/val images of ``segmentation.relabel_traversals`` into ``folder/predicted``,
    its class-balanced confident pixels are kept (``folder/selected``), and with
    ``horizon_adjusted_source`` the first round's adjusted source (the pseudo_labels
    stage's ``adjusted_source/``, beside its training set) joins them
    (``folder/retrain2``), as in the first round. Returns the set's folder."""
    from semloc.weak import build_retrain2, predict_masks

    seg = ctx.cfg["segmentation"]
    table = GeoImageTable.load(ctx.outputs["split"]["table"])
    traversals = _relabel_traversals(ctx, table)
    predict_masks(
        labeller,
        table,
        folder / "predicted",
        traversals=traversals,
        image_size=seg["image_size"],
        progress=ctx.progress,
        scales=seg["label_scales"],
    )
    _select(ctx, folder / "predicted", folder / "selected", traversals)
    if not seg["horizon_adjusted_source"]:
        return str(folder / "selected")
    source = Path(ctx.outputs["pseudo_labels"]["training"]).parent / "adjusted_source"
    build_retrain2(folder / "selected", source, folder / "retrain2", seed=ctx.seed)
    return str(folder / "retrain2")


def _all_rows(ctx: Context) -> Outputs:
    """``pseudo_labels`` with a reused segmenter: nothing is labelled or picked, so the
    localization table keeps every row of the split (queries of ``data.query_traversals``)."""
    table = GeoImageTable.load(ctx.outputs["split"]["table"])
    return {"localization": _localization_table(ctx, table)}


def _masks(ctx: Context) -> Outputs:
    """Masks of every localization image by the retrained segmenter, or the reused one."""
    from semloc.weak import predict_masks

    predicted = ctx.folder / "predicted"
    predict_masks(
        ctx.cfg["segmentation"]["reuse"] or ctx.outputs["retrain"]["ckpt"],
        ctx.localization(),
        predicted,
        image_size=ctx.cfg["segmentation"]["image_size"],
        progress=ctx.progress,
    )
    return {"table": str(predicted), "mask_dir": str(predicted / "labels")}


def _netvlad(part: str) -> Callable[[Context], Outputs]:
    def run(ctx: Context) -> Outputs:
        data = table_overrides(ctx.localization())
        if part == "sd":
            data["mask_dir"] = ctx.outputs["masks"]["mask_dir"]
        overrides = {
            "data": data,
            "model": {
                "init_args": {"centroids_cache": str(ctx.folder / "centroids.pt"), "seed": ctx.seed}
            },
        }
        return {"ckpt": ctx.fit(ctx.cfg["netvlad"][part], overrides)}

    return run


def _stores(ctx: Context) -> Outputs:
    from semloc.tasks.extract import extract_store

    batch = ctx.cfg["evaluation"]["batch_size"]
    out = {}
    for part in ("ld", "sd"):
        ckpt = ctx.outputs[f"{part}_netvlad"]["ckpt"]
        extract_store(ckpt, ctx.localization(), ctx.folder / part, batch_size=batch)
        out[part] = str(ctx.folder / part)
    return out


def _fusion(ctx: Context) -> Outputs:
    stores = ctx.outputs["stores"]
    overrides = {
        "data": table_overrides(ctx.localization(), descriptor_stores=[stores["sd"], stores["ld"]])
    }
    return {"ckpt": ctx.fit(ctx.cfg["fusion"], overrides)}


def _search(ctx: Context) -> Outputs:
    from semloc.pipeline.split_search import search_split
    from semloc.retrieval.list_fusion.choice import choose_hybrid
    from semloc.retrieval.search import save_results

    ev = ctx.cfg["evaluation"]
    table = GeoImageTable.load(ctx.outputs["masks"]["table"])  # label_path: predicted masks
    results = {
        split: search_split(table, split, ctx.outputs, ctx.cfg["keypoint"], ev["batch_size"])
        for split in ("val", "test")
    }
    db_val, q_val = table.database_and_queries("val")
    ks = {split: min(ev["k"], len(table.database_and_queries(split)[0])) for split in results}
    hybrids = {}
    for name, pair in ctx.cfg["hybrid"]["pairs"].items():
        (ld, sd), val = pair["inputs"], results["val"]
        choice = choose_hybrid(
            val[ld], val[sd], q_val, db_val, pair["rule"], k=ks["val"], radius_m=ev["radius_m"]
        )
        hybrids[name] = {"inputs": [ld, sd], **choice.to_dict()}
        for split, found in results.items():
            found[name] = choice.apply(found[ld], found[sd], ks[split])
    for split, found in results.items():
        save_results(found, ctx.folder / split)
    write_json_atomic(ctx.folder / "hybrids.json", hybrids)
    return {"results": str(ctx.folder), "hybrids": hybrids}


def _rerank(ctx: Context) -> Outputs:
    """The ``rerank`` block's methods re-ranked on val and test (plain and semantic)."""
    from semloc.pipeline.rerank_stage import run_rerank

    table, results = ctx.outputs["masks"]["table"], ctx.outputs["search"]["results"]
    return run_rerank(ctx.cfg, table, results, ctx.folder)


def _report(ctx: Context) -> Outputs:
    from semloc.pipeline.cache import resumed_stages
    from semloc.reporting.pipeline_report import write_pipeline_report

    report = write_pipeline_report(ctx.cfg, ctx.outputs, ctx.out, resumed_stages(ctx.out))
    return {"report": str(report)}


def _section(*path: str) -> Callable[[dict], Any]:
    """The part of the config at ``path`` (a stage's settings)."""

    def pick(cfg: dict) -> Any:
        for key in path:
            cfg = cfg[key]
        return cfg

    return pick


SELF_TRAINING_FIELDS = (
    "selection",
    "keep_fraction",
    "rounds",
    "relabel_traversals",
    "init_from_teacher",
    "image_size",
    "label_scales",
)


def _segmentation_settings(part: str) -> Callable[[dict], Any]:
    def pick(cfg: dict) -> Any:
        seg = cfg["segmentation"]
        settings = {"fit": seg[part], "source": [seg["source"], seg["source_path"]]}
        if part == "retrain":
            settings["self_training"] = {k: seg[k] for k in SELF_TRAINING_FIELDS}
        return settings

    return pick


STAGES: tuple[Stage, ...] = (
    Stage("data", (), _section("data"), _data),
    Stage("split", ("data",), _section("data"), _split),
    Stage("teacher", ("data",), _segmentation_settings("teacher"), _teacher),
    Stage(
        "pseudo_labels",
        ("data", "split", "teacher"),  # data: where the labelled source set is
        lambda cfg: {
            "segmentation": cfg["segmentation"],
            "query_traversals": cfg["data"]["query_traversals"],
        },
        _pseudo_labels,
    ),
    Stage(
        "retrain",
        ("split", "teacher", "pseudo_labels"),
        _segmentation_settings("retrain"),
        _retrain,
    ),
    Stage("masks", ("pseudo_labels", "retrain"), _section("segmentation", "image_size"), _masks),
    Stage("ld_netvlad", ("pseudo_labels",), _section("netvlad", "ld"), _netvlad("ld")),
    Stage("sd_netvlad", ("pseudo_labels", "masks"), _section("netvlad", "sd"), _netvlad("sd")),
    Stage(
        "stores",
        ("pseudo_labels", "ld_netvlad", "sd_netvlad"),
        _section("evaluation", "batch_size"),
        _stores,
    ),
    Stage("fusion", ("pseudo_labels", "stores"), _section("fusion"), _fusion),
    Stage(
        "search",
        ("masks", "stores", "fusion"),
        lambda cfg: {k: cfg[k] for k in ("keypoint", "hybrid", "evaluation")},
        _search,
    ),
    Stage("report", ("masks", "search"), _section("evaluation"), _report),
)
STAGE_NAMES = tuple(stage.name for stage in STAGES)
# with a rerank block: the rerank stage before the report, which reads it
RERANKED = (
    Stage("rerank", ("masks", "search"), _section("rerank"), _rerank),
    Stage("report", ("masks", "search", "rerank"), _section("evaluation"), _report),
)
SHARED_STAGES = ("data", "split")  # the dataset and its split: the same for every seed
# with segmentation.reuse: no segmenter trained, these two stages in their place
REUSED_SEGMENTER = {
    "pseudo_labels": Stage(
        "pseudo_labels", ("split",), _section("data", "query_traversals"), _all_rows
    ),
    "masks": Stage(
        "masks",
        ("pseudo_labels",),
        lambda cfg: {k: cfg["segmentation"][k] for k in ("reuse", "reuse_sha256", "image_size")},
        _masks,
    ),
}


TRAINING_SECTIONS = {
    "teacher": ("segmentation", "teacher"),
    "retrain": ("segmentation", "retrain"),
    "ld_netvlad": ("netvlad", "ld"),
    "sd_netvlad": ("netvlad", "sd"),
    "fusion": ("fusion",),
}
"""The stages that are a ``semloc fit``, with the config section they fit."""


def check_training_sections(cfg: dict, out: Path) -> None:
    """Dry-parse the fit of every training stage of the run (:func:`check_section`), so a
    bad key or type in a fit config or its overrides stops the run before its first
    stage, in one line naming the section (``netvlad.ld``) and the field."""
    for stage in stages_for(cfg):
        path = TRAINING_SECTIONS.get(stage.name)
        if path is not None:
            section = cfg[path[0]] if len(path) == 1 else cfg[path[0]][path[1]]
            check_section(".".join(path), section, out / "data")


def stages_for(cfg: dict) -> tuple[Stage, ...]:
    """The stages a run of ``cfg`` runs, in order: :data:`STAGES`, or with
    ``segmentation.reuse`` (the thesis segmented Malaga with the RobotCar Retrained-2
    model, without retraining) all but ``teacher`` and ``retrain``, with
    ``pseudo_labels`` keeping every row and ``masks`` reading the reused checkpoint. With
    ``rerank.methods``, the ``rerank`` stage runs before the report (:data:`RERANKED`)."""
    stages = STAGES
    if cfg["segmentation"]["reuse"] is not None:
        stages = tuple(
            REUSED_SEGMENTER.get(stage.name, stage)
            for stage in STAGES
            if stage.name not in ("teacher", "retrain")
        )
    if cfg.get("rerank", {}).get("methods"):
        stages = (*stages[:-1], *RERANKED)
    return stages
