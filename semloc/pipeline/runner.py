"""``semloc pipeline``: run the stages in order, skipping the finished ones (see cache.py)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path

from rich.console import Console

from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic
from semloc.pipeline import cache
from semloc.pipeline.config import load_config
from semloc.pipeline.stages import STAGE_NAMES, STAGES, Context


def _forced(force: Iterable[str]) -> set[str]:
    names = set(force)
    if "all" in names:
        return set(STAGE_NAMES)
    unknown = sorted(names - set(STAGE_NAMES))
    if unknown:
        raise SemlocInputError(f"--force {unknown[0]}: no such stage ({', '.join(STAGE_NAMES)})")
    return names


def run_pipeline(
    config: str | Path,
    out: str | Path,
    quick: bool = False,
    force: Iterable[str] = (),
    progress: bool = True,
) -> dict[str, dict]:
    """Run (or continue) the pipeline of ``config`` in ``out``; returns each stage's record.

    The config is validated completely before the first stage. A stage whose key (its
    settings and its inputs' records) matches its finished record is skipped;
    ``force`` names stages to rerun (``all`` for every one), and whatever reads from
    a rerun stage reruns too. An interrupted run continues in the same folders; a
    second run in the same folder at the same time is refused.
    """
    cfg = load_config(config, quick=quick)
    forced = _forced(force)
    out = Path(out)
    with cache.run_lock(out):
        return _run_stages(cfg, out, forced, {"config": str(config), "quick": quick}, progress)


def _run_stages(
    cfg: dict, out: Path, forced: set[str], invocation: dict, progress: bool
) -> dict[str, dict]:
    write_json_atomic(out / "pipeline_config.json", {**invocation, **cfg})
    console = Console(stderr=True)
    records: dict[str, dict] = {}
    for stage in STAGES:
        folder = out / stage.name
        upstream = [records[name] for name in stage.inputs]
        key = cache.stage_key(stage.name, stage.settings(cfg), upstream)
        done = None if stage.name in forced else cache.finished_record(folder, key)
        if done is not None:
            console.print(f"[dim]stage {stage.name}: unchanged, skipped[/dim]")
            records[stage.name] = {**done, "skipped": True}
            continue
        resumed = cache.start(folder, key, fresh=stage.name in forced)
        console.rule(f"stage {stage.name}" + (" (resuming)" if resumed else ""))
        ctx = Context(cfg, out, folder, {n: records[n]["outputs"] for n in stage.inputs}, progress)
        started = time.perf_counter()
        outputs = stage.run(ctx)
        records[stage.name] = {
            **cache.finish(folder, key, outputs, time.perf_counter() - started),
            "skipped": False,
        }
        console.print(f"stage {stage.name}: done in {records[stage.name]['seconds']:.1f} s")
    return records
