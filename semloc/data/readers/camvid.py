"""CamVid (Brostow et al. 2009): the segmentation pre-training set of thesis Section 3.2.

Layout (the SegNet tutorial copy)::

    <root>/train/*.png|jpg       <root>/trainannot/<same stem>.png     (also val, test)

A label is either ``<stem>.png``, a class-id map already in the 11-class SegNet
order of :mod:`semloc.data.palette` (void 11), or ``<stem>_L.png``, the original
colour-coded label with the 32 CamVid classes (colours of CamVid's
``label_colors.txt``). The annotation folder may also be named ``<split>_labels``
(the common Kaggle copy, which has ``_L.png`` labels). Colour labels are grouped into
the 11 classes as SegNet did (:data:`CAMVID32_TO_11`) and written once, as id maps,
under ``label_cache`` (default ``<root>/labels11``), which then is ``label_path``.

Every row is a ``database`` image of its folder's split; the traversal is the drive
(the file-name prefix, e.g. ``0001TP``, ``Seq05VD``), frames in name order. CamVid
has no GPS and no place-recognition ground truth: ``positives={}``, a
segmentation-only table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from semloc.data.images import load_rgb
from semloc.data.palette import (
    BICYCLIST,
    BUILDING,
    CAR,
    FENCE,
    PAVEMENT,
    PEDESTRIAN,
    POLE,
    ROAD,
    SIGN_SYMBOL,
    SKY,
    TREE,
    VOID,
)
from semloc.data.readers.common import list_images, relative_posix, require_dataset_dir
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import write_with_atomic

SPLIT_FOLDERS = ("train", "val", "test")
ANNOTATION_SUFFIXES = ("annot", "_labels")
COLOUR_SUFFIX = "_L"

# The 32 classes of CamVid's label_colors.txt and their RGB colours.
CAMVID32_COLOURS: dict[str, tuple[int, int, int]] = {
    "Animal": (64, 128, 64),
    "Archway": (192, 0, 128),
    "Bicyclist": (0, 128, 192),
    "Bridge": (0, 128, 64),
    "Building": (128, 0, 0),
    "Car": (64, 0, 128),
    "CartLuggagePram": (64, 0, 192),
    "Child": (192, 128, 64),
    "Column_Pole": (192, 192, 128),
    "Fence": (64, 64, 128),
    "LaneMkgsDriv": (128, 0, 192),
    "LaneMkgsNonDriv": (192, 0, 64),
    "Misc_Text": (128, 128, 64),
    "MotorcycleScooter": (192, 0, 192),
    "OtherMoving": (128, 64, 64),
    "ParkingBlock": (64, 192, 128),
    "Pedestrian": (64, 64, 0),
    "Road": (128, 64, 128),
    "RoadShoulder": (128, 128, 192),
    "Sidewalk": (0, 0, 192),
    "SignSymbol": (192, 128, 128),
    "Sky": (128, 128, 128),
    "SUVPickupTruck": (64, 128, 192),
    "TrafficCone": (0, 0, 64),
    "TrafficLight": (0, 64, 64),
    "Train": (192, 64, 128),
    "Tree": (128, 128, 0),
    "Truck_Bus": (192, 128, 192),
    "Tunnel": (64, 0, 64),
    "VegetationMisc": (192, 192, 0),
    "Void": (0, 0, 0),
    "Wall": (64, 192, 0),
}

# SegNet's grouping of the 32 classes into 11 (as in MathWorks' camvidPixelLabelIDs,
# "following the original SegNet training methodology"); Void stays void.
CAMVID32_TO_11: dict[str, int] = {
    "Sky": SKY,
    "Bridge": BUILDING,
    "Building": BUILDING,
    "Wall": BUILDING,
    "Tunnel": BUILDING,
    "Archway": BUILDING,
    "Column_Pole": POLE,
    "TrafficCone": POLE,
    "Road": ROAD,
    "LaneMkgsDriv": ROAD,
    "LaneMkgsNonDriv": ROAD,
    "Sidewalk": PAVEMENT,
    "ParkingBlock": PAVEMENT,
    "RoadShoulder": PAVEMENT,
    "Tree": TREE,
    "VegetationMisc": TREE,
    "SignSymbol": SIGN_SYMBOL,
    "Misc_Text": SIGN_SYMBOL,
    "TrafficLight": SIGN_SYMBOL,
    "Fence": FENCE,
    "Car": CAR,
    "SUVPickupTruck": CAR,
    "Truck_Bus": CAR,
    "Train": CAR,
    "OtherMoving": CAR,
    "Pedestrian": PEDESTRIAN,
    "Child": PEDESTRIAN,
    "CartLuggagePram": PEDESTRIAN,
    "Animal": PEDESTRIAN,
    "Bicyclist": BICYCLIST,
    "MotorcycleScooter": BICYCLIST,
    "Void": VOID,
}


def _rgb_code(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.int64)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


_CODES = _rgb_code(np.array(list(CAMVID32_COLOURS.values())))
_ORDER = np.argsort(_CODES)
_SORTED_CODES = _CODES[_ORDER]
_SORTED_IDS = np.array([CAMVID32_TO_11[name] for name in CAMVID32_COLOURS], np.uint8)[_ORDER]


def colour_labels_to_ids(rgb: np.ndarray, source: str = "<labels>") -> np.ndarray:
    """(H, W, 3) colour-coded 32-class CamVid label -> (H, W) uint8 11-class ids (void 11).

    Raises naming ``source`` if a colour is not one of the 32 (e.g. a JPEG-compressed
    or resized label image).
    """
    codes = _rgb_code(rgb)
    pos = np.clip(np.searchsorted(_SORTED_CODES, codes), 0, len(_SORTED_CODES) - 1)
    unknown = _SORTED_CODES[pos] != codes
    if unknown.any():
        y, x = np.argwhere(unknown)[0]
        raise SemlocInputError(
            f"{source}: {int(unknown.sum())} pixels have colours that are not CamVid classes, "
            f"e.g. {tuple(int(v) for v in rgb[y, x])} at row {y}, column {x} "
            "(labels must be lossless, unresized PNGs)"
        )
    return _SORTED_IDS[pos]


def _annotation_dir(root: Path, split: str) -> Path | None:
    found = [root / f"{split}{s}" for s in ANNOTATION_SUFFIXES if (root / f"{split}{s}").is_dir()]
    return found[0] if found else None


def is_camvid_layout(root: Path) -> bool:
    """True when ``root`` has a split folder (``train/``, ``val/`` or ``test/``: CamVid-C
    has only ``test/``) and its annotation folder."""
    return any(
        (root / split).is_dir() and _annotation_dir(root, split) is not None
        for split in SPLIT_FOLDERS
    )


def _label_for(image: Path, annotations: Path, cache: Path) -> Path:
    """The 11-class id map of ``image``: the label itself, or its converted colour label."""
    ids = annotations / f"{image.stem}.png"
    if ids.is_file():
        return ids
    colour = annotations / f"{image.stem}{COLOUR_SUFFIX}.png"
    if not colour.is_file():
        raise SemlocInputError(f"{image}: no label {ids.name} or {colour.name} in {annotations}")
    converted = cache / annotations.name / f"{image.stem}.png"
    if not converted.is_file() or converted.stat().st_mtime < colour.stat().st_mtime:
        labels = colour_labels_to_ids(load_rgb(colour), str(colour))
        try:
            write_with_atomic(converted, lambda p: Image.fromarray(labels).save(p, format="PNG"))
        except (OSError, SemlocInputError) as exc:
            raise SemlocInputError(
                f"cannot write the 11-class label converted from {colour} ({exc}); "
                "pass label_cache= a writable folder"
            ) from None
    return converted


def read_camvid(root: str | Path, label_cache: str | Path | None = None) -> GeoImageTable:
    """Read a CamVid folder (see the module docstring) into a segmentation-only table."""
    root = require_dataset_dir(root)
    if not is_camvid_layout(root):
        raise SemlocInputError(
            f"{root}: not a CamVid folder (expected train/, val/ or test/ with <split>annot/ "
            "or <split>_labels/)"
        )
    cache = Path(label_cache) if label_cache is not None else root / "labels11"
    records = []
    for split in SPLIT_FOLDERS:
        annotations = _annotation_dir(root, split)
        if not (root / split).is_dir() or annotations is None:
            continue
        for image in list_images(root / split):
            records.append(
                {
                    "path": relative_posix(image, root),
                    "traversal": image.stem.split("_")[0],
                    "role": "database",
                    "split": split,
                    "lat": np.nan,
                    "lon": np.nan,
                    "label_path": relative_posix(_label_for(image, annotations, cache), root),
                }
            )
    records.sort(key=lambda r: Path(str(r["path"])).name)  # drive, then frame number
    return GeoImageTable.from_records(records, root=root, positives={}, source=str(root))
