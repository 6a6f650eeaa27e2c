"""``semloc pipeline``: run the stages in order, skipping the finished ones (see cache.py)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path

from rich.console import Console

from semloc.errors import SemlocInputError
from semloc.io import claim_output_dir, write_json_atomic
from semloc.pipeline import cache
from semloc.pipeline.config import load_config
from semloc.pipeline.stages import (
    SHARED_STAGES,
    Context,
    Stage,
    check_k_against_the_map,
    check_training_sections,
    stages_for,
)
from semloc.reporting.seeds_report import write_runs_report
from semloc.signals import Interrupted

CONFIG_ECHO = "pipeline_config.json"


def _forced(force: Iterable[str], stages: tuple[Stage, ...]) -> set[str]:
    """The stages ``--force`` names (``all``: every one), each one this run runs."""
    names, run = set(force), [stage.name for stage in stages]
    if "all" in names:
        return set(run)
    unknown = sorted(names - set(run))
    if unknown:
        raise SemlocInputError(f"--force {unknown[0]}: no such stage ({', '.join(run)})")
    return names


def run_pipeline(
    config: str | Path,
    out: str | Path,
    quick: bool = False,
    force: Iterable[str] = (),
    progress: bool = True,
) -> dict[str, dict]:
    """Run (or continue) the pipeline of ``config`` in ``out``; returns each stage's record.

    The config is validated completely before the first stage (each training stage's fit
    dry-parsed by LightningCLI too); the stages of the run
    (:func:`~semloc.pipeline.stages.stages_for`) are printed first. A stage whose key (its
    settings and its inputs' records) matches its finished record is skipped;
    ``force`` names stages to rerun (``all`` for every one), and whatever reads from
    a rerun stage reruns too. An interrupted run continues in the same folders; a
    second run in the same folder at the same time is refused, and so is a folder that is
    not a run folder (:func:`semloc.io.claim_output_dir`).
    """
    cfg = load_config(config, quick=quick)
    forced = _forced(force, stages_for(cfg))
    check_training_sections(cfg, Path(out))
    # after every check, before any write; a run folder of before the marker holds
    # pipeline_config.json, which every run writes first, or at least the run's lock
    out = claim_output_dir(out, "a pipeline run folder", legacy=(CONFIG_ECHO, cache.LOCK))
    with cache.run_lock(out):
        return _run_stages(cfg, out, forced, {"config": str(config), "quick": quick}, progress)


def _run_stages(
    cfg: dict, out: Path, forced: set[str], invocation: dict, progress: bool
) -> dict[str, dict]:
    """The shared stages once, then every other stage per training seed. One seed runs in
    ``out`` itself; several each in ``out/seed-<s>/`` (with its own report there), and
    ``out/report.{md,json}`` gathers them as mean ± std with the gains' intervals. With
    ``data.split_variants``, the data stage runs once and each variant ``v`` runs its
    split and everything after it in ``out/variant-<v>/``, the report gathering all runs."""
    write_json_atomic(out / CONFIG_ECHO, {**invocation, **cfg})
    runner = _StageRunner(cfg, forced, progress)
    names = ", ".join(stage.name for stage in runner.stages)
    runner.console.print(f"stages: {names}", soft_wrap=True)
    variants = cfg["data"]["split_variants"]
    if variants is None:
        records, runs = runner.run_variant(out, {})
        if len(runs) > 1:
            report = write_runs_report(cfg, runs, out)
            records["report"] = {"outputs": {"report": str(report)}, "skipped": False}
        return records
    shared = {"data": runner.run(runner.stage("data"), out, out, None, {})}
    records, runs = dict(shared), {}
    for v in variants:
        runner.console.rule(f"[bold]split variant {v}")
        variant = _StageRunner(variant_config(cfg, v), forced, progress)
        done, mine = variant.run_variant(out / f"variant-{v}", shared)
        records |= {f"variant-{v}/{name}": r for name, r in done.items() if name not in shared}
        runs |= {f"variant-{v}" + (f"/{label}" if label else ""): o for label, o in mine.items()}
    report = write_runs_report(cfg, runs, out, variants)
    records["report"] = {"outputs": {"report": str(report)}, "skipped": False}
    return records


def variant_config(cfg: dict, variant: int) -> dict:
    """``cfg`` for split variant ``variant``: that variant cut anew (``resplit``), so that a
    dataset that comes split (SynthTown) gets each variant's own split too."""
    data = {**cfg["data"], "split_variant": variant, "split_variants": None, "resplit": True}
    return {**cfg, "data": data}


class _StageRunner:
    """Runs one stage with its cache record (skip, resume or start over)."""

    def __init__(self, cfg: dict, forced: set[str], progress: bool) -> None:
        self.cfg, self.forced, self.progress = cfg, forced, progress
        self.stages = stages_for(cfg)
        self.console = Console(stderr=True)

    def stage(self, name: str) -> Stage:
        """The stage called ``name``."""
        return next(stage for stage in self.stages if stage.name == name)

    def run_variant(
        self, root: Path, shared: dict[str, dict]
    ) -> tuple[dict[str, dict], dict[str, dict]]:
        """The shared stages not yet in ``shared``, then the per-seed stages of every seed
        in ``root`` (one seed) or ``root/seed-<s>/``. Returns the records (a seed's under
        ``seed-<s>/<stage>``) and each run's outputs by its folder under ``root`` ("" for
        ``root`` itself)."""
        shared = dict(shared)
        for stage in self.stages:
            if stage.name in SHARED_STAGES and stage.name not in shared:
                shared[stage.name] = self.run(stage, root, root, None, shared)
        check_k_against_the_map(self.cfg, shared["split"]["outputs"])
        seeds = self.cfg["seeds"]
        if len(seeds) == 1:
            seeded = self.run_seed(seeds[0], root, shared)
            return shared | seeded, {"": {name: r["outputs"] for name, r in seeded.items()}}
        records, runs = dict(shared), {}
        for seed in seeds:
            self.console.rule(f"[bold]training seed {seed}")
            seeded = self.run_seed(seed, root / f"seed-{seed}", shared)
            runs[f"seed-{seed}"] = {name: r["outputs"] for name, r in seeded.items()}
            records |= {f"seed-{seed}/{name}": r for name, r in seeded.items()}
        return records, runs

    def run_seed(self, seed: int, root: Path, shared: dict[str, dict]) -> dict[str, dict]:
        """Every per-seed stage in ``root`` (its report too), reading the shared records."""
        records = dict(shared)
        for stage in self.stages:
            if stage.name not in SHARED_STAGES:
                records[stage.name] = self.run(stage, root, root, seed, records)
        return {name: r for name, r in records.items() if name not in shared}

    def run(
        self, stage: Stage, root: Path, report_dir: Path, seed: int | None, records: dict
    ) -> dict:
        """The record of ``stage`` in ``root/<stage>``: its finished one when the key (its
        settings, its seed and its inputs' records) is unchanged, else a fresh run's."""
        folder = root / stage.name
        upstream = [records[name] for name in stage.inputs]
        settings = stage.settings(self.cfg)
        if seed is not None:
            settings = {"settings": settings, "seed": seed}
        key = cache.stage_key(stage.name, settings, upstream)
        done = None if stage.name in self.forced else cache.finished_record(folder, key)
        if done is not None:
            self.console.print(f"[dim]stage {stage.name}: unchanged, skipped[/dim]")
            return {**done, "skipped": True}
        resumed = cache.start(folder, key, fresh=stage.name in self.forced)
        self.console.rule(f"stage {stage.name}" + (" (resuming)" if resumed else ""))
        inputs = {n: records[n]["outputs"] for n in stage.inputs}
        ctx = Context(self.cfg, report_dir, folder, inputs, self.progress, seed=seed or 0)
        started = time.perf_counter()
        try:
            outputs = stage.run(ctx)
        except (Interrupted, KeyboardInterrupt):  # no record: a rerun resumes the stage
            self.console.print(f"stage {stage.name}: interrupted, not recorded; rerun to resume")
            raise
        seconds = time.perf_counter() - started
        record = cache.finish(folder, key, outputs, seconds, seed=seed, resumed=resumed)
        self.console.print(f"stage {stage.name}: done in {record['seconds']:.1f} s")
        return {**record, "skipped": False}
