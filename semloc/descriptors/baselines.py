"""Descriptors of whole tables for the non-learnt baselines, with a progress bar.

``thumbnail`` reads each RGB image; ``sd_handcrafted_gt`` reads each ground-truth
label map (``label_path``) and applies the class-ratio pyramid (Eq. 3.1), which is
the upper bound of the hand-crafted SD-VL: what it scores with a perfect segmenter.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from semloc.errors import SemlocInputError

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

# The methods import what they use when they run: the CLI reads BASELINES for its
# --methods choices, and its --help must not import torch.


def _thumbnail(table: GeoImageTable, row) -> np.ndarray:
    from semloc.data.images import load_rgb
    from semloc.descriptors.thumbnail import grey_thumbnail

    return grey_thumbnail(load_rgb(table.resolve(row.path)))


def _sd_handcrafted_gt(table: GeoImageTable, row) -> np.ndarray:
    from semloc.data.images import load_label
    from semloc.descriptors.handcrafted import class_ratio_pyramid

    if not row.label_path:
        raise SemlocInputError(
            f"{table.source}: row {row.path!r} has no label_path (needed by sd_handcrafted_gt)"
        )
    return class_ratio_pyramid(load_label(table.resolve(row.label_path)))


BASELINES: dict[str, Callable[[GeoImageTable, object], np.ndarray]] = {
    "thumbnail": _thumbnail,
    "sd_handcrafted_gt": _sd_handcrafted_gt,
}


def describe_table(table: GeoImageTable, method: str, progress: bool = True) -> np.ndarray:
    """(n, d) float32 descriptors of every row of ``table`` with a named baseline method."""
    if method not in BASELINES:
        raise SemlocInputError(f"unknown method {method!r}; expected one of {sorted(BASELINES)}")
    from rich.console import Console
    from rich.progress import track

    fn = BASELINES[method]
    rows: Iterable[Any] = table.records()
    if progress:
        rows = track(
            rows,
            total=len(table),
            description=f"{method:>18}",
            transient=True,
            console=Console(stderr=True),
        )
    return np.stack([fn(table, row) for row in rows]).astype(np.float32)
