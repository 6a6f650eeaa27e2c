"""Latency of the full online localization path on this CPU, for a 10k-image prior map.

One query at a time through :meth:`semloc.zoo.Localizer.localize` of the demo localizer
(``zoo/bundles/localizer-synthtown-small``): segment (DeepLabV3+), LD and SD descriptors
(NetVLAD on the photograph and on the colour-coded segmentation), two exact faiss
searches, decision-level fusion (Eq. 3.6). Measured at the demo models' input size
(120x160) and with the three networks run at 240x320 (the bundles' ``image_size``
changed in memory: the same weights, a 4x larger input; accuracy is not measured there).

The 10k map is built from the real one: the 408 SynthTown map descriptors of each
method are tiled (25 copies) and every copy after the first perturbed with Gaussian
noise (``--noise`` x the descriptors' typical nearest-neighbour distance) and
re-normalised, so the searched vectors have the real dimension and distribution; the
table rows are tiled alike. Peak RAM is the process's maximum resident set size (most
of it is the imported libraries: it is also recorded right after the imports).
Writes benchmarks/results/localize.json.
Usage: python scripts/bench_localize.py [--queries 30] [--map-size 10000]
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import resource
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from semloc.data.images import load_rgb
from semloc.data.palette import colorize
from semloc.data.table import GeoImageTable
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.index import build_index
from semloc.zoo.cards import find_card
from semloc.zoo.localizer import Localizer

REPO = Path(__file__).resolve().parents[1]
BUNDLE = "localizer-synthtown-small"
SIZES = {"demo_120x160": None, "240x320": (240, 320)}


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def median_nn_distance(real: np.ndarray) -> float:
    """Median distance of each row to its nearest other row (exact search)."""
    return float(np.median(build_index(real).search(real, k=2).distances[:, 1]))


def perturbed(rows: np.ndarray, scale: float, rng: np.random.Generator) -> np.ndarray:
    """``rows`` plus isotropic Gaussian noise of expected norm ``scale``, L2-normalised."""
    noisy = rows + rng.normal(0, scale / np.sqrt(rows.shape[1]), rows.shape).astype(np.float32)
    return noisy / np.linalg.norm(noisy, axis=1, keepdims=True)


def tiled_copies(
    real: np.ndarray, copies: int, noise: float, seed: int = 0
) -> Iterator[np.ndarray]:
    """The real rows, then ``copies - 1`` copies of them, each perturbed (:func:`perturbed`)
    with ``noise`` x their median nearest-neighbour distance: a large map with the real
    rows' dimension and distribution, one copy at a time (so it can be streamed to disk)."""
    rng = np.random.default_rng(seed)
    scale = noise * median_nn_distance(real)
    yield real / np.linalg.norm(real, axis=1, keepdims=True)
    for _ in range(copies - 1):
        yield perturbed(real, scale, rng)


def _tiled_map(localizer: Localizer, size: int, noise: float, seed: int = 0) -> dict:
    """Replace the localizer's map by ``size`` rows tiled from the real one (see docstring)."""
    n = len(localizer.table)
    copies = -(-size // n)
    for method, index in localizer.indexes.items():
        real = index.index.reconstruct_n(0, n)
        vectors = np.concatenate(list(tiled_copies(real, copies, noise, seed)))[:size]
        localizer.indexes[method] = build_index(vectors)
    df = pd.concat(
        [
            localizer.table.df.assign(path=lambda d, t=t: f"tile{t:02d}/" + d["path"])
            for t in range(copies)
        ]
    ).iloc[:size]
    localizer.table = GeoImageTable(df.reset_index(drop=True), source="tiled map")
    return {"rows": size, "tiled_from": n, "copies": copies, "noise": noise}


def _at_size(localizer: Localizer, size: tuple[int, int] | None) -> Localizer:
    """A copy whose three networks run at ``size`` (H, W) (same weights)."""
    if size is None:
        return localizer
    resized = copy.copy(localizer)
    resized.models = {}
    for role, model in localizer.models.items():
        clone = copy.copy(model)
        clone.spec = copy.deepcopy(model.spec)
        clone.spec["input"]["image_size"] = list(size)
        resized.models[role] = clone
    return resized


def _stage_times(localizer: Localizer, image: np.ndarray) -> dict[str, float]:
    """Milliseconds of each stage of one query (the steps of ``localize``)."""
    m, times = localizer.models, {}

    def timed(name, fn):
        start = time.perf_counter()
        out = fn()
        times[name] = (time.perf_counter() - start) * 1e3
        return out

    labels = timed("segment", lambda: m["segmentation"].segment([image]))
    ld = timed("ld_descriptor", lambda: m["ld"].describe([image]).numpy())
    sd = timed("sd_descriptor", lambda: m["sd"].describe([colorize(labels[0])]).numpy())
    found = timed(
        "two_searches",
        lambda: {
            n: localizer.indexes[n].search(d, k=localizer.k) for n, d in (("ld", ld), ("sd", sd))
        },
    )
    timed("fusion", lambda: localizer.fuse(found["sd"], found["ld"]))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=30)
    parser.add_argument("--map-size", type=int, default=10_000)
    parser.add_argument("--noise", type=float, default=0.5)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/localize.json")
    args = parser.parse_args()

    rss_imports = _peak_rss_mb()  # torch, smp, faiss, albumentations, ... already imported
    start = time.perf_counter()
    localizer = Localizer.load(BUNDLE)
    load_s = time.perf_counter() - start
    rss_loaded = _peak_rss_mb()
    map_info = _tiled_map(localizer, args.map_size, args.noise)
    samples = find_card(BUNDLE).bundle_folder().parents[1] / "samples"
    queries = sorted(samples.glob("*.png"))
    images = [load_rgb(queries[i % len(queries)]) for i in range(args.queries)]
    results = {}
    for label, size in SIZES.items():
        loc = _at_size(localizer, size)
        for image in images[:3]:  # warm-up
            loc.localize(image)
        totals, stages = [], []
        for image in images:
            t0 = time.perf_counter()
            loc.localize(image)
            totals.append((time.perf_counter() - t0) * 1e3)
            stages.append(_stage_times(loc, image))
        results[label] = {
            "network_input_hw": list(size or localizer.models["ld"].image_size),
            "ms_per_query_median": round(statistics.median(totals), 2),
            "ms_per_query_mean": round(statistics.fmean(totals), 2),
            "ms_per_query_p90": round(float(np.percentile(totals, 90)), 2),
            "stage_ms_median": {
                k: round(statistics.median(s[k] for s in stages), 2) for k in stages[0]
            },
        }
        print(label, results[label])
    report = {
        "cpu": cpu_record(),
        "what": "semloc.zoo.Localizer.localize, one query at a time (segment + LD + SD + 2 exact "
        "faiss searches + Eq. 3.6 fusion), demo localizer bundle",
        "bundle": BUNDLE,
        "map": map_info
        | {
            "how": "the real 408-image SynthTown map descriptors tiled 25x; copies after the "
            "first perturbed with Gaussian noise (noise x median nearest-neighbour distance) "
            "and L2-normalised; table rows tiled",
            "dims": {m: i.dim for m, i in localizer.indexes.items()},
            "index": "faiss IndexFlatL2 (exact)",
        },
        "queries": args.queries,
        "query_images": "SynthTown small test queries (zoo/samples), 160x120 PNG",
        "results": results,
        "load_s": round(load_s, 2),
        "peak_rss_mb": round(_peak_rss_mb(), 1),
        "peak_rss_after_imports_mb": round(rss_imports, 1),
        "peak_rss_after_load_mb": round(rss_loaded, 1),
        "machine": {
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(),
            "note": "2 cores shared with other jobs: numbers are upper bounds",
        },
        "torch": torch.__version__,
    }
    write_json_atomic(args.out, report)
    print(f"{args.out}: peak RSS {report['peak_rss_mb']} MB")


if __name__ == "__main__":
    main()
