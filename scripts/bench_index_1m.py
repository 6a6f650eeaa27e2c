"""A map of a million images: faiss index kinds built and searched at 1M x 256, side by side.

The map is simulated from real descriptors, as ``scripts/bench_localize.py`` does: the 408
256-d (PCA'd, L2-normalised) LD descriptors of the demo localizer map
(``zoo/bundles/localizer-synthtown-small/map/ld``) tiled ``ceil(n / 408)`` times, every
copy after the first perturbed with isotropic Gaussian noise of expected norm
``--noise`` x the real rows' median nearest-neighbour distance and re-normalised
(:func:`bench_localize.tiled_copies`), cut to ``--n`` rows and written chunk by chunk to a
descriptor store under ``--work`` (never into the repository). The ``--queries`` queries
are map rows drawn with a fixed seed and perturbed alike with ``--query-noise``.

Stages, each resumable (what a stage wrote under ``--work`` is reused by the next run):

1. ``simulate``: the map and query stores;
2. ``truth``: the exact top-10 of every query, a faiss flat search over the memmapped
   map 65,536 rows at a time (never all of it in RAM);
3. ``build``: one ``semloc index build`` process per variant (:data:`VARIANTS`), its wall
   seconds and peak RSS (``os.wait4``: that child's own ``ru_maxrss``);
4. ``search``: per variant, query-time setting and load mode (in RAM / ``--mmap``) a fresh
   worker process (this script with ``--worker``) loads the index, searches all queries
   in one batch and then ``--single`` queries one at a time; its peak RSS, the resident
   anonymous and file-backed memory at the end (``/proc/self/status``: mmap'd index pages
   are file-backed, reclaimable page cache) and recall@10 against stage 2.

``--stages`` picks which of 2-4 run (the stores of stage 1 are always checked); with
``--stages report`` none does, and only the JSON entry is assembled from everything
measured so far, also by runs with other ``--variants``. Results merge into the ``"1M"``
entry of benchmarks/results/retrieval.json (other entries kept), each figure with the
command that produced it.
Usage: flock /tmp/semloc.lock python scripts/bench_index_1m.py [--n 1000000] [--variants ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import faiss
import numpy as np
from bench_retrieval import REPO, K, merge_json

from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter, is_complete_store
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.index import DescriptorIndex, recall_vs_exact
from semloc.retrieval.search import SearchResult

REAL_STORE = REPO / "zoo/bundles/localizer-synthtown-small/map/ld"
TRUTH_CHUNK = 1 << 16  # map rows per exact-search chunk (64 MiB of 256-d float32)
Setting = dict[str, int]
VARIANTS: dict[str, tuple[str, dict[str, int], list[Setting]]] = {
    # name: (kind, build params, query-time settings); nlist defaults to sqrt(n) = 1000
    "ivfpq_m64": ("ivfpq", {"m": 64}, [{"nprobe": 16}, {"nprobe": 64}]),
    "ivfpq_m32_refine": (
        "ivfpq",
        {"m": 32, "refine": 10},
        [{"nprobe": 16, "refine": r} for r in (1, 10, 50, 100)],
    ),
    "ivfsq8": ("ivfsq8", {}, [{"nprobe": p} for p in (1, 2, 4, 8, 16)]),
    "ivfflat": ("ivfflat", {}, [{"nprobe": p} for p in (1, 4, 8)]),
    "hnsw": ("hnsw", {}, [{"efSearch": e} for e in (128, 512, 1024)]),
}
DEFAULT_VARIANTS = ("ivfpq_m64", "ivfpq_m32_refine", "ivfsq8", "ivfflat")
CHOSEN = "ivfsq8 nprobe=16 mmap"  # docs/retrieval.md: smallest index and build that meet TARGET
TARGET = {"recall@10_vs_exact": 0.95, "ms_per_query": 10.0, "peak_rss_mb": 2048}
MODES = ("ram", "mmap")


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def _params_text(params: dict[str, int]) -> str:
    return ",".join(f"{key}={value}" for key, value in params.items())


# ------------------------------------------------------------------ stage 1: simulate
def simulate(work: Path, n: int, queries: int, noise: float, query_noise: float) -> dict:
    """Write the map and query stores under ``work`` (kept when already complete)."""
    # imported here: bench_localize pulls in pandas and the zoo, which the measured
    # worker processes (also this script) must not carry
    from bench_localize import median_nn_distance, perturbed, tiled_copies

    real = DescriptorStore.open(REAL_STORE)
    base = np.array(real.vectors)
    copies = -(-n // len(base))
    meta = {key: real.meta[key] for key in ("model_id", "model_hash", "modality")}
    meta |= {"normalisation": "l2", "simulated": f"{copies} noisy tiles of {REAL_STORE.name}"}
    map_meta = {
        **meta,
        "traversal": "simulated-map",
        "paths": [f"tile{i // len(base):04d}/{real.paths[i % len(base)]}" for i in range(n)],
    }
    if not is_complete_store(work / "map", base.shape[1], map_meta):
        with DescriptorStoreWriter(work / "map", n, base.shape[1], map_meta, resume=True) as w:
            done = w.rows_done
            for copy, rows in enumerate(tiled_copies(base, copies, noise)):
                start = copy * len(base)
                if start + len(rows) > done:  # resume: regenerate, skip what is written
                    w.write(rows[max(0, done - start) : n - start])
                if copy % 200 == 0:
                    _log(f"simulate: {min(n, start + len(rows))} / {n} map rows")
    db = DescriptorStore.open(work / "map")
    rng = np.random.default_rng(1)
    rows = np.sort(rng.choice(n, size=queries, replace=False))
    query_meta = {**meta, "traversal": "simulated-queries", "paths": [db.paths[i] for i in rows]}
    if not is_complete_store(work / "queries", base.shape[1], query_meta):
        scale = query_noise * median_nn_distance(base)
        with DescriptorStoreWriter(work / "queries", queries, base.shape[1], query_meta) as w:
            w.write(perturbed(np.array(db.vectors[rows]), scale, rng))
    return {
        "source": str(REAL_STORE.relative_to(REPO)),
        "source_rows": len(base),
        "dim": int(base.shape[1]),
        "n": n,
        "copies": copies,
        "noise": noise,
        "query_noise": query_noise,
        "how": (
            f"the {len(base)} real rows tiled {copies}x, copies after the first plus isotropic "
            "Gaussian noise of expected norm noise x the real rows' median nearest-neighbour "
            f"distance ({median_nn_distance(base):.3f}), L2-normalised, first n rows kept "
            "(bench_localize.tiled_copies, seed 0); queries: map rows drawn with seed 1, "
            "perturbed alike with query_noise"
        ),
    }


# --------------------------------------------------------------------- stage 2: truth
def exact_truth(work: Path) -> SearchResult:
    """Exact top-``K`` of every query over the memmapped map, 65,536 rows at a time."""
    path = work / "truth.npz"
    if path.is_file():
        with np.load(path) as saved:
            return SearchResult(saved["indices"], saved["distances"])
    db, q = DescriptorStore.open(work / "map"), DescriptorStore.open(work / "queries")
    heap = faiss.ResultHeap(len(q), K)
    queries = np.ascontiguousarray(q.vectors)
    for start in range(0, len(db), TRUTH_CHUNK):
        chunk = np.ascontiguousarray(db.vectors[start : start + TRUTH_CHUNK])
        distances, indices = faiss.knn(queries, chunk, K)
        heap.add_result(distances, indices + start)
        if start // TRUTH_CHUNK % 4 == 0:
            _log(f"truth: {start + len(chunk)} / {len(db)} rows")
    heap.finalize()
    truth = SearchResult(heap.I.astype(np.int64), np.sqrt(np.maximum(heap.D, 0)))
    np.savez(path, indices=truth.indices, distances=truth.distances)
    return truth


# ---------------------------------------------------------------- stages 3-4: measure
def _run_measured(cmd: list[str]) -> tuple[float, float, str]:
    """``(wall seconds, peak RSS MiB, stdout)`` of one child process (its own rusage)."""
    start = time.perf_counter()
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert child.stdout is not None
    out = child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {child.returncode}")
    return time.perf_counter() - start, usage.ru_maxrss / 1024, out


def _digest(path: Path) -> str | None:
    """sha256 of a file, ``None`` when it does not exist."""
    if not path.is_file():
        return None
    with path.open("rb") as file:
        return hashlib.file_digest(file, "sha256").hexdigest()


def _shown(path: Path) -> str:
    """``path`` relative to the repository (where commands run) when it is inside it."""
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def _build_command(work: Path, name: str) -> list[str]:
    """The ``semloc index build`` of variant ``name`` (paths relative to the repository)."""
    kind, params, _ = VARIANTS[name]
    cmd = ["semloc", "index", "build", "--store", _shown(work / "map")]
    cmd += ["--out", _shown(work / f"index-{name}"), "--kind", kind]
    return cmd + (["--params", _params_text(params)] if params else [])


def _search_command(work: Path, name: str, setting: Setting, mode: str, single: int) -> list[str]:
    """The worker process of one search (paths relative to the repository)."""
    result = _shown(work / f"found-{name}-{_params_text(setting)}-{mode}.npy")
    cmd = ["python", "scripts/bench_index_1m.py", "--worker", _shown(work / f"index-{name}")]
    cmd += ["--params", _params_text(setting), "--result", result, "--single", str(single)]
    return cmd + ["--work", _shown(work)] + (["--mmap"] if mode == "mmap" else [])


def build(work: Path, name: str, done: dict, searches: dict) -> dict:
    """Build variant ``name`` with the CLI, unless ``done`` (the cache) has it; a rebuild
    that writes a different index file drops the variant's cached ``searches``."""
    kind, _, _ = VARIANTS[name]
    folder, cmd = work / f"index-{name}", _build_command(work, name)
    if name in done and (folder / "index.json").is_file():
        return done[name]
    _log(f"build {name}: {' '.join(cmd)}")
    before = _digest(folder / "index.faiss")
    wall, rss, _ = _run_measured(cmd)
    if _digest(folder / "index.faiss") != before:  # searches measured another index
        for key in [key for key in searches if key.split()[0] == name]:
            del searches[key]
    size = sum(f.stat().st_size for f in folder.iterdir())
    meta = json.loads((folder / "index.json").read_text())
    entry = {
        "kind": kind,
        "params": meta["params"],
        "build_s": round(wall, 1),
        "build_peak_rss_mb": round(rss),
        "index_mb_on_disk": round(size / 2**20),
    }
    _log(f"build {name}: {entry}")
    return entry


def search(work: Path, name: str, setting: Setting, mode: str, args: argparse.Namespace) -> dict:
    """One worker process: load ``name`` (``mode``), search at ``setting``; its figures."""
    cmd = _search_command(work, name, setting, mode, args.single)
    wall, rss, out = _run_measured([sys.executable, *cmd[1:]])
    figures = json.loads(out.strip().splitlines()[-1])
    found = SearchResult(np.load(REPO / cmd[cmd.index("--result") + 1]), np.zeros(0, np.float32))
    return {
        "search_params": setting,
        "load": mode,
        "recall@10_vs_exact": round(recall_vs_exact(found, exact_truth(work)), 4),
        **figures,
        "search_peak_rss_mb": round(rss),
        "process_s": round(wall, 1),
    }


def worker(args: argparse.Namespace) -> None:
    """The measured search process: load, one batched search, single queries; JSON on stdout."""
    rss_before_load = _status_mib()["VmRSS"]  # the imported libraries
    start = time.perf_counter()
    index = DescriptorIndex.load(args.worker, mmap=args.mmap)
    load_s = time.perf_counter() - start
    index.set_search_params(**dict(_parse(args.params)))
    queries = np.array(DescriptorStore.open(args.work / "queries").vectors)
    index.search(queries[:16], k=K)  # warm-up
    start = time.perf_counter()
    found = index.search(queries, k=K)
    batch_ms = 1e3 * (time.perf_counter() - start) / len(queries)
    single = []
    for row in queries[: args.single]:
        start = time.perf_counter()
        index.search(row[None], k=K)
        single.append(1e3 * (time.perf_counter() - start))
    np.save(args.result, found.indices)
    mib = _status_mib()
    figures = {
        "rss_mb_before_load": round(rss_before_load),
        "load_s": round(load_s, 2),
        "ms_per_query_batch": round(batch_ms, 3),
        "ms_per_query_single_median": round(float(np.median(single)), 3),
        "ms_per_query_single_p90": round(float(np.percentile(single, 90)), 3),
        "rss_anon_mb_at_end": round(mib["RssAnon"]),
        "rss_file_mb_at_end": round(mib["RssFile"]),
    }
    print(json.dumps(figures))


def _status_mib() -> dict[str, float]:
    """The memory lines of ``/proc/self/status`` (``VmRSS``, ``RssAnon``, ...) in MiB."""
    lines = Path("/proc/self/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in lines)
    return {k: int(v.split()[0]) / 1024 for k, v in fields.items() if v.strip().endswith("kB")}


def _meets_target(built: dict, searched: dict) -> bool:
    """Whether one build + search setting meets :data:`TARGET`."""
    ms = max(searched["ms_per_query_batch"], searched["ms_per_query_single_median"])
    rss = max(built["build_peak_rss_mb"], searched["search_peak_rss_mb"])
    return (
        searched["recall@10_vs_exact"] >= TARGET["recall@10_vs_exact"]
        and ms <= TARGET["ms_per_query"]
        and rss <= TARGET["peak_rss_mb"]
    )


def _parse(text: str) -> list[tuple[str, int]]:
    return [(key, int(value)) for key, value in (item.split("=") for item in text.split(","))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="map images")
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--noise", type=float, default=0.5, help="x median NN distance")
    parser.add_argument("--query-noise", type=float, default=0.5, help="x median NN distance")
    parser.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=DEFAULT_VARIANTS)
    parser.add_argument("--single", type=int, default=200, help="queries timed one at a time")
    parser.add_argument("--stages", default="simulate,truth,build,search")
    parser.add_argument("--work", type=Path, default=REPO / "runs/bench-index-1m")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/retrieval.json")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)  # internal: one search
    parser.add_argument("--params", default="", help=argparse.SUPPRESS)
    parser.add_argument("--result", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--mmap", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return 0

    stages = args.stages.split(",")
    work = args.work / f"n{args.n}"
    work.mkdir(parents=True, exist_ok=True)
    cache_path = work / "measured.json"
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    database = simulate(work, args.n, args.queries, args.noise, args.query_noise)
    if "truth" in stages:
        start = time.perf_counter()
        exact_truth(work)
        _log(f"truth ready ({time.perf_counter() - start:.1f} s)")
    for name in args.variants if "build" in stages else ():
        builds, searches = cache.setdefault("builds", {}), cache.setdefault("searches", {})
        builds[name] = build(work, name, builds, searches)
        write_json_atomic(cache_path, cache)
    for name in args.variants if "search" in stages else ():
        for setting in VARIANTS[name][2]:
            for mode in MODES:
                key = f"{name} {_params_text(setting)} {mode}"
                if key not in cache.setdefault("searches", {}):
                    cache["searches"][key] = search(work, name, setting, mode, args)
                    write_json_atomic(cache_path, cache)
                _log(f"search {key}: {cache['searches'][key]}")
    measured = [name for name in VARIANTS if name in cache.get("builds", {})]  # all runs
    variants = {
        name: {
            **cache["builds"][name],
            "command": " ".join(_build_command(work, name)),
            "searches": [
                {
                    **v,
                    "meets_target": _meets_target(cache["builds"][name], v),
                    "command": " ".join(
                        _search_command(work, name, v["search_params"], v["load"], args.single)
                    ),
                }
                for k, v in cache["searches"].items()
                if k.split()[0] == name
            ],
        }
        for name in measured
    }
    options = f"--n {args.n} --queries {args.queries} --noise {args.noise} "
    options += f"--query-noise {args.query_noise} --single {args.single}"
    entry = {
        "cpu": cpu_record(),
        "command": "flock /tmp/semloc.lock python scripts/bench_index_1m.py "
        f"{options} --variants {' '.join(measured)}",
        "database": database,
        "queries": args.queries,
        "k": K,
        "target": TARGET
        | {
            "what": "recall >= 0.95, median single and batched ms/query <= 10, build and "
            "search peak RSS <= 2 GiB"
        },
        "chosen": CHOSEN if CHOSEN.split()[0] in variants else None,
        "variants": variants,
        "environment": {
            "faiss": faiss.__version__,
            "faiss_omp_threads": faiss.omp_get_max_threads(),
            "cpu_count": os.cpu_count(),
            "note": "2 cores shared with other engineers' jobs: times are upper bounds",
        },
    }
    merge_json(args.out, {"1M" if args.n == 1_000_000 else f"n{args.n}": entry})
    _log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
