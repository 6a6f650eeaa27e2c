"""Ranked database lists of every method of the pipeline for one split's queries.

The methods and how each ranks the database are those of the registry
:mod:`semloc.retrieval.method_registry`; this module binds them to the pipeline's outputs
(descriptor stores, predicted masks, the fusion checkpoint). Decision-level hybrids
(Eq. 3.6) fuse two of them (:mod:`semloc.retrieval.list_fusion.choice`); their W is chosen on
the validation split only.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from semloc.data.descriptor_data import ConcatenatedDescriptors
from semloc.data.table import GeoImageTable
from semloc.descriptors.baselines import describe_table
from semloc.retrieval.index import build_index
from semloc.retrieval.keypoints import keypoint_search
from semloc.retrieval.method_registry import METHODS, SINGLE_METHODS
from semloc.retrieval.scoring import MAX_N
from semloc.retrieval.search import SearchResult


def fusion_descriptors(
    checkpoint: Path, stores: list[str], table: GeoImageTable, batch_size: int
) -> np.ndarray:
    """Hybrid-VL_FL descriptors: the trained FusionNet applied to [SD ‖ LD] of each row."""
    from semloc.tasks.fusion import FusionModule

    module = FusionModule.load_from_checkpoint(checkpoint, map_location="cpu")
    assert module.net is not None, "a trained FusionModule checkpoint records in_dim"
    net = module.net.eval()
    inputs = torch.from_numpy(ConcatenatedDescriptors(stores).vectors(table))
    with torch.no_grad():
        chunks = [net(inputs[i : i + batch_size]) for i in range(0, len(inputs), batch_size)]
    return torch.cat(chunks).numpy()


def describe(
    method: str, table: GeoImageTable, outputs: Mapping[str, Mapping], batch_size: int
) -> np.ndarray:
    """(n, d) descriptors of ``table``'s rows for a descriptor-based method."""
    stores, spec = outputs["stores"], METHODS[method]
    if spec.ranking == "store":
        return ConcatenatedDescriptors([stores[spec.store]]).vectors(table)
    if spec.ranking == "handcrafted":  # label_path = the retrained segmenter's masks
        return describe_table(table, "sd_handcrafted_gt", progress=False)
    if spec.ranking == "fusion_net":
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
    database, queries = table.database_and_queries(split)
    rows = table.subset(table.rows_of_split(split))
    is_db = rows.is_database()  # same row order as database_and_queries
    k = min(MAX_N, len(database))
    results = {}
    for method in SINGLE_METHODS:
        if METHODS[method].has_descriptor:
            vectors = describe(method, rows, outputs, batch_size)  # one pass (one model load)
            results[method] = build_index(vectors[is_db]).search(vectors[~is_db], k=k)
        else:
            results[method] = keypoint_search(
                database,
                queries,
                k=k,
                method=keypoint["method"],
                max_keypoints=keypoint["max_keypoints"],
                ratio=keypoint["ratio"],
            )
    return results
