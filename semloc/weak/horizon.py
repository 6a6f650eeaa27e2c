"""Horizon level: estimation from label maps or camera pitch, and adjustment (thesis Fig. 4.4).

A segmentation model trained at one camera tilt segments images taken at another
tilt poorly (thesis Section 3.2, Fig. 4.4). The thesis therefore moved the horizon
of the CamVid training images to the horizon level of RobotCar Seasons before
retraining (*Retrained-2*). Here:

* :func:`estimate_horizon` finds the horizon row of label maps: per image, the
  topmost ground (road, pavement) pixels of the central columns, where the road runs
  towards the vanishing point; the median over images makes it robust.
* :func:`horizon_from_pitch` gives it from a known camera pitch.
* :func:`adjust_horizon` moves the horizon of an image and its label map from one
  row to another, keeping the image size; :func:`adjust_dataset` does it for a
  whole labelled dataset and writes a new one.

Horizon levels are fractions of the image height (0 = top edge, 1 = bottom edge).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from rich.console import Console
from rich.progress import Progress

from semloc.data.images import load_label, load_rgb
from semloc.data.palette import PAVEMENT, ROAD, VOID
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.weak._common import (
    output_keys,
    prepare_output,
    refuse_same_folder,
    require_labels,
    save_png,
    table_id,
)

GROUND_CLASSES = (ROAD, PAVEMENT)
CENTRE_FRACTION = 1 / 3  # the central third of the columns looks down the road
TOP_QUANTILE = 0.1  # of the per-column topmost ground rows: ignores a few stray pixels
MIN_GROUND_COLUMNS = 0.25  # fraction of the central columns that must show ground
ECHO = "horizon.json"
Mode = Literal["pad", "crop"]
MODES = ("pad", "crop")


def image_horizon(label: np.ndarray) -> float | None:
    """Horizon level of one (H, W) label map, or None when too little ground is visible.

    For each of the central columns the topmost ground row is where the road meets
    the facades or the sky: at or just below the vanishing line, the more so the
    farther the road is seen. A low quantile over the columns gives the level.
    """
    label = np.asarray(label)
    if label.ndim != 2:
        raise SemlocInputError(f"label map must be (H, W), got shape {label.shape}")
    height, width = label.shape
    lo = int(width * (1 - CENTRE_FRACTION) / 2)
    centre = np.isin(label[:, lo : width - lo], GROUND_CLASSES)
    has_ground = centre.any(axis=0)
    if has_ground.mean() < MIN_GROUND_COLUMNS:
        return None
    tops = centre.argmax(axis=0)[has_ground]
    return float(np.quantile(tops, TOP_QUANTILE)) / height


def estimate_horizon(labels: np.ndarray | Iterable[np.ndarray]) -> float:
    """Horizon level (fraction of the height) of label maps: the median over the images.

    ``labels`` is one (H, W) map, an (N, H, W) stack or any iterable of (H, W) maps
    (a generator keeps memory bounded). Images showing too little road or pavement
    in their central columns are skipped; raises when none is left.
    """
    if isinstance(labels, np.ndarray) and labels.ndim == 2:
        labels = [labels]
    levels = [h for h in map(image_horizon, labels) if h is not None]
    if not levels:
        raise SemlocInputError(
            "cannot estimate the horizon: no label map shows road or pavement in its centre"
        )
    return float(np.median(levels))


def table_horizon(table: GeoImageTable, max_images: int | None = None) -> float:
    """Horizon level of the label maps (``label_path``) of a table, read one at a time.

    ``max_images`` evenly spaced rows are used when given (enough for a median).
    """
    paths = [p for p in table.paths("label_path") if p]
    if not paths:
        raise SemlocInputError(f"{table.source}: field 'label_path' is empty in every row")
    if max_images is not None and len(paths) > max_images:
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_images).astype(int)]
    return estimate_horizon(load_label(table.resolve(p)) for p in paths)


def horizon_from_pitch(pitch_deg: float, fov_v_deg: float) -> float:
    """Horizon level of a pinhole camera pitched ``pitch_deg`` up (negative: down).

    With the principal point at the image centre, the horizon lies
    ``tan(pitch) / (2 tan(fov_v / 2))`` image heights below the centre.
    """
    if not 0.0 < fov_v_deg < 180.0:
        raise SemlocInputError(
            f"vertical field of view must be in (0, 180) degrees, got {fov_v_deg}"
        )
    level = 0.5 + math.tan(math.radians(pitch_deg)) / (2 * math.tan(math.radians(fov_v_deg) / 2))
    if not 0.0 <= level <= 1.0:
        raise SemlocInputError(
            f"pitch {pitch_deg} degrees puts the horizon outside a {fov_v_deg} degree view"
        )
    return level


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise SemlocInputError(f"horizon adjustment mode must be 'pad' or 'crop', got {mode!r}")


def _check_level(name: str, value: float) -> float:
    if not 0.0 <= value <= 1.0:
        raise SemlocInputError(
            f"{name} must be a fraction of the image height in [0, 1], got {value}"
        )
    return float(value)


def horizon_warp(
    size: tuple[int, int], source: float, target: float, mode: Mode = "pad"
) -> np.ndarray:
    """The 2x3 affine map from output to input pixel coordinates that moves the horizon.

    ``size`` is (height, width). ``"pad"``: a vertical shift by a whole number of rows
    (no resampling); rows moved in from outside are padding. ``"crop"``: the largest
    window of the input's aspect ratio whose horizon sits at ``target`` is scaled up
    to the full size (no padding, but a zoom).
    """
    height, width = size
    source, target = _check_level("source horizon", source), _check_level("target horizon", target)
    _check_mode(mode)
    if mode == "pad":
        return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, round((source - target) * height)]])
    scale = min(
        1.0,
        source / target if target > 0 else math.inf,
        (1 - source) / (1 - target) if target < 1 else math.inf,
    )
    top, left = (source - target * scale) * height, (1 - scale) * width / 2
    # output pixel centre (x + 0.5) -> input position left + scale * (x + 0.5) -> index - 0.5
    shift = 0.5 * scale - 0.5
    return np.array([[scale, 0.0, left + shift], [0.0, scale, top + shift]])


def adjust_horizon(
    image: np.ndarray,
    label: np.ndarray | None,
    source_horizon: float,
    target_horizon: float,
    mode: Mode = "pad",
) -> tuple[np.ndarray, np.ndarray | None]:
    """Move the horizon of an image and its label map (None: an image alone) from
    ``source_horizon`` to ``target_horizon``.

    Both keep their size. The image is resampled bilinearly (padding: its edge rows
    repeated), the labels with nearest neighbour (padding: void, 11), through the same
    map (:func:`horizon_warp`), so labels stay aligned with the image. Thesis Fig. 4.4.
    """
    if label is not None and image.shape[:2] != label.shape:
        raise SemlocInputError(
            f"image {image.shape[:2]} and label map {label.shape} differ in size"
        )
    height, width = image.shape[:2]
    warp = horizon_warp((height, width), source_horizon, target_horizon, mode)
    flags = cv2.WARP_INVERSE_MAP
    image_out = cv2.warpAffine(
        image,
        warp,
        (width, height),
        flags=flags | cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    if label is None:
        return image_out, None
    label_out = cv2.warpAffine(
        np.ascontiguousarray(label, dtype=np.uint8),
        warp,
        (width, height),
        flags=flags | cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=VOID,
    )
    return image_out, label_out


def adjust_dataset(
    source: GeoImageTable | str | Path,
    target_horizon: float,
    out: str | Path,
    source_horizon: float | None = None,
    mode: Mode = "pad",
    progress: bool = True,
) -> GeoImageTable:
    """Write a horizon-adjusted copy of a dataset (thesis Section 3.2, Fig. 4.4): of its
    images, and of its label maps when every row has one (they stay aligned).

    Args:
        source: a table, or a folder/manifest readable by
            :func:`~semloc.data.readers.read_dataset`. Without a ``label_path`` on every
            row only the images are moved (the localization images, Fig. 4.4) and
            ``source_horizon`` must be given.
        target_horizon: horizon level to move to (e.g. :func:`table_horizon` of the
            localization images' predicted labels, or :func:`horizon_from_pitch`).
        out: output folder: ``rgb/<path>.png``, ``labels/<path>.png`` (with labels),
            ``manifest.csv`` (paths relative to ``out``) and ``horizon.json`` (the levels
            used).
        source_horizon: the source's horizon level; estimated from its labels when None.
        mode: ``"pad"`` (shift, pad with void) or ``"crop"`` (crop and zoom), see
            :func:`horizon_warp`.
        progress: show a progress bar on stderr.

    Rerunning with the same parameters keeps the images already written.
    """
    out = Path(out)
    if not isinstance(source, GeoImageTable):
        refuse_same_folder(out, Path(source))
        source = read_dataset(source)
    labelled = bool((source.column("label_path") != "").all())
    if source_horizon is None:
        require_labels(source, "horizon estimation")
        source_horizon = table_horizon(source)
    _check_mode(mode)
    echo = {
        "source": table_id(source),
        "source_horizon": _check_level("source horizon", source_horizon),
        "target_horizon": _check_level("target horizon", target_horizon),
        "mode": mode,
        "labels": labelled,
    }
    resume = prepare_output(out, ECHO, echo)
    keys = output_keys(source)
    images = [f"rgb/{k}" for k in keys]
    labels = [f"labels/{k}" for k in keys] if labelled else [""] * len(keys)
    rows = zip(source.paths(), source.paths("label_path"), images, labels, strict=True)
    with Progress(console=Console(stderr=True), disable=not progress, transient=True) as bar:
        for path, label_path, image_out, label_out in bar.track(list(rows), description="horizon"):
            written = [out / image_out] + ([out / label_out] if labelled else [])
            if resume and all(f.is_file() for f in written):
                continue
            image, label = adjust_horizon(
                load_rgb(source.resolve(path)),
                load_label(source.resolve(label_path)) if labelled else None,
                source_horizon,
                target_horizon,
                mode,
            )
            save_png(out / image_out, image)
            if label is not None:
                save_png(out / label_out, label)
    adjusted = source.rebased(out, images, label_path=labels)
    adjusted.save(out / "manifest.csv")
    return adjusted
