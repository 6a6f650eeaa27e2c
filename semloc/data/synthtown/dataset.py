"""Writing a SynthTown dataset: images, label maps, manifests and the config echo.

Layout of ``out``::

    synthtown.json                      config echo (preset, seed, size, all parameters)
    manifest.csv                        GeoImageTable of the main city (geographic splits)
    <traversal>/rgb/NNNNNN.png          colour images
    <traversal>/labels/NNNNNN.png       uint8 CamVid class ids
    source-city/manifest.csv            GeoImageTable of the source-domain city
    source-city/{rgb,labels}/NNNNNN.png

Files are written atomically. Rerunning with the same configuration into the same
folder keeps frames already written (an interrupted run resumes); a different
configuration replaces a previous SynthTown output; any other non-empty folder is
refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from functools import partial
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path

import numpy as np
from PIL import Image
from rich.console import Console
from rich.progress import Progress

from semloc import __version__
from semloc.data.splits import assign_geographic_splits
from semloc.data.synthtown.conditions import CONDITIONS
from semloc.data.synthtown.frames import FramePlan, SceneCache, plan_traversal
from semloc.data.synthtown.presets import SOURCE_CITY, TRAVERSAL_NAMES, Preset, get_preset
from semloc.data.synthtown.world import World, build_world
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic, write_with_atomic

CONFIG_FILE = "synthtown.json"
MANIFEST = "manifest.csv"
MIN_SIZE, MAX_SIZE = (16, 12), (1280, 960)
CHUNK_FRAMES = 24
PNG_LEVEL = 1  # fast; sensor noise makes the images nearly incompressible anyway


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise SemlocInputError(f"size must be (width, height) in pixels, got {size!r}") from None
    if not (MIN_SIZE[0] <= w <= MAX_SIZE[0] and MIN_SIZE[1] <= h <= MAX_SIZE[1]):
        raise SemlocInputError(
            f"size {w}x{h} out of range: width {MIN_SIZE[0]}..{MAX_SIZE[0]}, "
            f"height {MIN_SIZE[1]}..{MAX_SIZE[1]} pixels"
        )
    return w, h


def config_echo(preset: Preset, seed: int, size: tuple[int, int]) -> dict:
    """All parameters that determine the output, with a hash of them."""
    conditions = sorted(
        {c for t in (*preset.traversals(), preset.source_traversal()) for c in t.conditions}
    )
    config = {
        "generator": "synthtown",
        "semloc_version": __version__,
        "preset": preset.name,
        "seed": seed,
        "size": list(size),
        "parameters": asdict(preset),
        "traversals": [asdict(t) for t in preset.traversals()],
        "source_traversal": asdict(preset.source_traversal()),
        "conditions": {name: asdict(CONDITIONS[name]) for name in conditions},
    }
    config = json.loads(json.dumps(config))
    config["config_hash"] = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    return config


def _prepare_output(out: Path, config: dict) -> bool:
    """Make ``out`` ready; True when it holds a run of the same config (resume)."""
    echo = out / CONFIG_FILE
    if echo.is_file():
        try:
            previous = json.loads(echo.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            previous = {}
        if previous.get("generator") == "synthtown":
            if previous.get("config_hash") == config["config_hash"]:
                return True
            for name in (*TRAVERSAL_NAMES, MANIFEST, CONFIG_FILE):
                path = out / name
                if path.is_dir():
                    shutil.rmtree(path)
                elif path.exists():
                    path.unlink()
            return False
    if out.exists() and not out.is_dir():
        raise SemlocInputError(f"{out}: output path exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise SemlocInputError(
            f"{out}: output folder exists and is not empty (and is not a SynthTown output); "
            "choose a new or empty folder"
        )
    return False


def _paths(plan: FramePlan) -> tuple[str, str]:
    """Image and label paths of a frame, relative to its manifest's folder."""
    prefix = "" if plan.traversal.name == SOURCE_CITY else f"{plan.traversal.name}/"
    name = f"{plan.frame:06d}.png"
    return f"{prefix}rgb/{name}", f"{prefix}labels/{name}"


def _record(world: World, plan: FramePlan) -> dict:
    """The manifest row of a frame (heading: compass degrees, clockwise from north)."""
    rgb, labels = _paths(plan)
    lat, lon = world.latlon(np.array([[plan.camera.x, plan.camera.y]]))[0]
    heading = (90.0 - np.degrees(plan.camera.yaw)) % 360.0
    condition = plan.condition if plan.traversal.role == "database" else plan.traversal.name
    return {
        "path": rgb,
        "traversal": plan.traversal.name,
        "role": plan.traversal.role,
        "lat": lat,
        "lon": lon,
        "frame": plan.frame,
        "split": "",
        "condition": condition,
        "heading": round(float(heading), 3),
        "label_path": labels,
    }


# ---------------------------------------------------------------- worker processes
_CACHES: dict[str, SceneCache] = {}  # per process: "main" and "source" city


def _init_worker(preset_name: str, seed: int) -> None:
    preset = get_preset(preset_name)
    _CACHES["main"] = SceneCache(build_world(preset.world, seed), seed)
    _CACHES["source"] = SceneCache(build_world(preset.source_world, seed), seed)


def _render_chunk(jobs: list[tuple[FramePlan, str, str]]) -> int:
    """Render and write frames ``(plan, folder, city)``; returns how many were done."""
    for plan, folder, city in jobs:
        frame = _CACHES[city].render(plan)
        rgb, labels = (Path(folder) / p for p in _paths(plan))
        for target, array in ((labels, frame.labels), (rgb, frame.rgb)):
            save = Image.fromarray(array).save
            write_with_atomic(target, partial(save, format="PNG", compress_level=PNG_LEVEL))
    return len(jobs)


def _run(jobs: list, preset: Preset, seed: int, workers: int, progress: bool) -> None:
    chunks = [jobs[i : i + CHUNK_FRAMES] for i in range(0, len(jobs), CHUNK_FRAMES)]
    with Progress(console=Console(stderr=True), disable=not progress, transient=True) as bar:
        task = bar.add_task(f"SynthTown {preset.name}", total=len(jobs))
        if workers <= 1:
            _init_worker(preset.name, seed)
            for chunk in chunks:
                bar.advance(task, _render_chunk(chunk))
            return
        ctx = get_context("fork" if "fork" in get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(workers, ctx, _init_worker, (preset.name, seed)) as pool:
            for done in pool.map(_render_chunk, chunks):
                bar.advance(task, done)


def _done(folder: Path, plan: FramePlan) -> bool:
    return all((folder / p).is_file() for p in _paths(plan))


def _table(world: World, plans: list[FramePlan], folder: Path, fractions) -> GeoImageTable:
    """The GeoImageTable of ``plans`` with geographic splits, saved to ``folder/manifest.csv``."""
    table = GeoImageTable.from_records(
        [_record(world, p) for p in plans], root=folder, source=str(folder / MANIFEST)
    )
    table = assign_geographic_splits(table, fractions=fractions, gap_m=25.0, variant=0)
    table.save(folder / MANIFEST)
    return table


def generate(
    preset: str,
    out: str | Path,
    seed: int = 0,
    size: tuple[int, int] | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> GeoImageTable:
    """Generate SynthTown ``preset`` into ``out`` and return the main city's GeoImageTable.

    ``size`` is (width, height) in pixels (default: the preset's). The main table
    has geographic train/val/test splits (thirds, 25 m guard gap); the source city's
    table (train/val, 80/20) is saved to ``out/source-city/manifest.csv``. ``workers``
    defaults to the preset's process count (capped by the CPUs available).
    """
    spec = get_preset(preset)
    size = _check_size(size if size is not None else spec.size)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SemlocInputError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    out = Path(out)
    config = config_echo(spec, seed, size)
    resume = _prepare_output(out, config)
    write_json_atomic(out / CONFIG_FILE, {**config, "status": "incomplete"})

    main_world, source_world = build_world(spec.world, seed), build_world(spec.source_world, seed)
    main = [
        p
        for t in spec.traversals()
        for p in plan_traversal(main_world, t, seed, size, spec.horizon)
    ]
    source = plan_traversal(source_world, spec.source_traversal(), seed, size, spec.source_horizon)
    source_dir = out / SOURCE_CITY
    jobs = [(p, str(out), "main") for p in main] + [(p, str(source_dir), "source") for p in source]
    if resume:
        jobs = [j for j in jobs if not _done(Path(j[1]), j[0])]
    n_workers = workers if workers is not None else min(spec.workers, os.cpu_count() or 1)
    _run(jobs, spec, seed, n_workers, progress)

    table = _table(main_world, main, out, (1 / 3, 1 / 3, 1 / 3))
    source_table = _table(source_world, source, source_dir, (0.8, 0.2, 0.0))
    counts = {t: int(n) for t, n in table.df["traversal"].value_counts(sort=False).items()}
    counts[SOURCE_CITY] = len(source_table)
    write_json_atomic(out / CONFIG_FILE, {**config, "status": "complete", "counts": counts})
    return table
