"""Hand-crafted semantic descriptor: the class-ratio pyramid of thesis Eq. 3.1.

For the whole segmented image and for every cell of each n×n grid, the fraction of
the region's pixels assigned to each semantic class is stored; the vectors are
concatenated: SD = [1 × n_SC] + n_SP · [1 × n_SC]. With the thesis default (whole
image + 2×2) and 7 classes this is 35-d (Fig. 3.10). Void pixels count in the
denominator (they belong to the region) but to no class.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from semloc.data.palette import CAMVID_CLASSES
from semloc.errors import SemlocInputError

# The thesis's seven classes (Section 3.3.2): Building, Car, Road, Sidewalk, Sky, Tree,
# Wall. In the CamVid-11 label set Sidewalk is "Pavement" and Wall does not exist: the
# 32 -> 11 mapping merges Wall into Building (semloc.data.readers.camvid). So on 11-class
# labels the subset holds six label ids (Building counts Wall too) and Eq. 3.1 with the
# whole image + 2x2 gives 30 values, not the thesis's 35.
THESIS7_NAMES = ("Building", "Car", "Road", "Sidewalk", "Sky", "Tree", "Wall")
THESIS7_IN_CAMVID11 = {"Sidewalk": "Pavement", "Wall": "Building"}
CLASS_SUBSETS = {
    "camvid11": CAMVID_CLASSES,
    "thesis7": tuple(dict.fromkeys(THESIS7_IN_CAMVID11.get(name, name) for name in THESIS7_NAMES)),
}
ALLOWED_GRIDS = (1, 2, 3, 4, 8)


def resolve_classes(classes: str | Sequence[str | int] | None) -> list[int]:
    """Class ids from a subset name, a list of names/ids, or None (all 11)."""
    if classes is None:
        classes = "camvid11"
    if isinstance(classes, str):
        if classes not in CLASS_SUBSETS:
            raise SemlocInputError(
                f"unknown class subset {classes!r}; expected one of {sorted(CLASS_SUBSETS)}"
            )
        classes = CLASS_SUBSETS[classes]
    ids = []
    for c in classes:
        if isinstance(c, str):
            if c not in CAMVID_CLASSES:
                raise SemlocInputError(f"unknown class {c!r}; expected one of {CAMVID_CLASSES}")
            ids.append(CAMVID_CLASSES.index(c))
        else:
            ids.append(int(c))
    return ids


def cell_bounds(size: int, n: int) -> list[tuple[int, int]]:
    """Integer [start, end) bounds of ``n`` near-equal cells covering ``size`` pixels."""
    edges = np.linspace(0, size, n + 1).round().astype(int)
    return list(zip(edges[:-1], edges[1:], strict=True))


def descriptor_dim(grids: Sequence[int] = (1, 2), classes=None) -> int:
    """Length of the pyramid descriptor: sum of g² cells × number of classes (Eq. 3.1)."""
    return sum(g * g for g in grids) * len(resolve_classes(classes))


def class_ratio_pyramid_soft(
    probs: torch.Tensor, grids: Sequence[int] = (1, 2), classes=None
) -> torch.Tensor:
    """Pyramid of mean class probabilities of a (B, C, H, W) soft segmentation → (B, D).

    Differentiable; on one-hot input it equals the class-pixel ratios of Eq. 3.1.
    Cells are ordered grid by grid, row-major within a grid.
    """
    if probs.ndim != 4:
        raise SemlocInputError(
            f"soft segmentation must be (B, C, H, W), got shape {tuple(probs.shape)}"
        )
    for g in grids:
        if g not in ALLOWED_GRIDS:
            raise SemlocInputError(f"grid {g} not supported; expected one of {ALLOWED_GRIDS}")
    ids = resolve_classes(classes)
    if max(ids) >= probs.shape[1]:
        raise SemlocInputError(f"class id {max(ids)} >= number of channels {probs.shape[1]}")
    sel = probs[:, ids]
    cells = []
    for g in grids:
        for y0, y1 in cell_bounds(sel.shape[2], g):
            for x0, x1 in cell_bounds(sel.shape[3], g):
                cells.append(sel[:, :, y0:y1, x0:x1].mean(dim=(2, 3)))
    return torch.cat(cells, dim=1)


def class_ratio_pyramid(
    labels: np.ndarray,
    grids: Sequence[int] = (1, 2),
    classes=None,
    n_classes: int = len(CAMVID_CLASSES),
) -> np.ndarray:
    """Eq. 3.1 on hard label maps: (H, W) or (B, H, W) class ids → (D,) or (B, D) float32.

    Ids ≥ ``n_classes`` (void, 255) belong to no class but still count as pixels.
    """
    labels = np.asarray(labels)
    single = labels.ndim == 2
    batch = torch.from_numpy(labels[None] if single else labels).long()
    valid = batch < n_classes
    onehot = torch.zeros(batch.shape[0], n_classes, *batch.shape[1:], dtype=torch.float32)
    onehot.scatter_(1, torch.where(valid, batch, 0)[:, None], valid[:, None].float())
    out = class_ratio_pyramid_soft(onehot, grids, classes).numpy()
    return out[0] if single else out
