"""Ranked database lists of every method of the pipeline for one split's queries.

Single methods (thesis Chapter 3): ``ld_netvlad`` and ``sd_netvlad`` (the two
descriptor stores), ``sd_handcrafted`` (Eq. 3.1 on the predicted masks),
``ld_keypoint`` (SIFT/ORB vote counting, Section 3.3.1) and ``hybrid_fl`` (FusionNet
on [SD ‖ LD], Section 3.5.2). Decision-level hybrids (Eq. 3.6) fuse two of them;
their W is chosen on the validation split only.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from semloc.data.descriptor_data import ConcatenatedDescriptors
from semloc.data.table import GeoImageTable
from semloc.descriptors.baselines import describe_table
from semloc.descriptors.keypoints import keypoint_search
from semloc.evaluation import MAX_N
from semloc.hybrid import FUSION_RULES
from semloc.retrieval import SearchResult, exact_search


def split_tables(table: GeoImageTable, split: str) -> tuple[GeoImageTable, GeoImageTable]:
    """The database and query rows of ``split``."""
    rows = table.df["split"].to_numpy() == split
    role = table.df["role"].to_numpy()
    return table.subset(rows & (role == "database")), table.subset(rows & (role == "query"))


def fusion_descriptors(
    checkpoint: Path, stores: list[str], table: GeoImageTable, batch_size: int
) -> np.ndarray:
    """Hybrid-VL_FL descriptors: the trained FusionNet applied to [SD ‖ LD] of each row."""
    from semloc.tasks.fusion import FusionModule

    net = FusionModule.load_from_checkpoint(checkpoint, map_location="cpu").net.eval()
    inputs = torch.from_numpy(ConcatenatedDescriptors(stores).vectors(table))
    with torch.no_grad():
        chunks = [net(inputs[i : i + batch_size]) for i in range(0, len(inputs), batch_size)]
    return torch.cat(chunks).numpy()


def describe(
    method: str, table: GeoImageTable, outputs: Mapping[str, Mapping], batch_size: int
) -> np.ndarray:
    """(n, d) descriptors of ``table``'s rows for a descriptor-based method."""
    stores = outputs["stores"]
    if method in ("ld_netvlad", "sd_netvlad"):
        return ConcatenatedDescriptors([stores[method[:2]]]).vectors(table)
    if method == "sd_handcrafted":  # label_path = the retrained segmenter's masks
        return describe_table(table, "sd_handcrafted_gt", progress=False)
    if method == "hybrid_fl":
        ckpt = Path(outputs["fusion"]["ckpt"])
        return fusion_descriptors(ckpt, [stores["sd"], stores["ld"]], table, batch_size)
    raise ValueError(f"no descriptor for method {method!r}")


def search_split(
    table: GeoImageTable,
    split: str,
    outputs: Mapping[str, Mapping],
    keypoint: Mapping,
    batch_size: int,
) -> dict[str, SearchResult]:
    """Top-``MAX_N`` lists of every single method for ``split``'s queries."""
    database, queries = split_tables(table, split)
    rows = table.subset(table.df["split"].to_numpy() == split)
    is_db = rows.df["role"].to_numpy() == "database"  # same order as split_tables' rows
    k = min(MAX_N, len(database))
    results = {}
    for method in ("ld_netvlad", "sd_netvlad", "sd_handcrafted", "hybrid_fl"):
        vectors = describe(method, rows, outputs, batch_size)  # one pass (one model load)
        results[method] = exact_search(vectors[~is_db], vectors[is_db], k=k)
    results["ld_keypoint"] = keypoint_search(
        database,
        queries,
        k=k,
        method=keypoint["method"],
        max_keypoints=keypoint["max_keypoints"],
        ratio=keypoint["ratio"],
    )
    return results


def top(result: SearchResult, k: int) -> SearchResult:
    """The first ``k`` columns of a result (Eq. 3.6 fuses two top-k lists, thesis k = 10)."""
    return SearchResult(result.indices[:, :k], result.distances[:, :k])


def fused(
    results: Mapping[str, SearchResult], pair: list[str], w: float, k: int, rule: str
) -> SearchResult:
    """``pair = [LD method, SD method]`` fused by ``rule`` (Eq. 3.6 or linear) with weight
    ``w`` on their top-k lists."""
    ld, sd = (top(results[m], k) for m in pair)
    return FUSION_RULES[rule](sd, ld, w)


def save_results(results: Mapping[str, SearchResult], folder: Path) -> None:
    """One ``<method>.npz`` (indices, distances) per method in ``folder`` (atomic writes)."""
    from semloc.io import write_with_atomic

    folder.mkdir(parents=True, exist_ok=True)
    for method, r in results.items():

        def write(path: Path, r: SearchResult = r) -> None:
            with path.open("wb") as f:
                np.savez(f, indices=r.indices, distances=r.distances)

        write_with_atomic(folder / f"{method}.npz", write)


def load_results(folder: Path) -> dict[str, SearchResult]:
    """The results :func:`save_results` wrote, by method name."""
    out = {}
    for path in sorted(folder.glob("*.npz")):
        with np.load(path) as z:
            out[path.stem] = SearchResult(z["indices"], z["distances"])
    return out
