"""CamVid-C: CamVid test under fixed synthetic adverse conditions, labels unchanged.

The ``conditions`` augmentation (:mod:`semloc.data.augment`) draws a random mix of
darkening, tints, weather and noise for training. A test of how a segmenter survives
night, dusk, fog, rain and snow needs the opposite: each condition alone, at one fixed
strength, the same pixels for everyone who builds it. :func:`build_camvid_c` writes one
CamVid-layout folder per condition (``<out>/<condition>/test/*.png`` and
``testannot/``), which the CamVid reader reads like CamVid itself:

- ``night``: gamma 1.5, then the channels scaled by 0.55 / 0.6 / 0.8 (a dark, blue
  light: CamVid's overcast mid-tones fall to about a third), sensor noise (std 0.03)
  and a slight blur;
- ``dusk``: gamma 1.3, an orange tint (1.1 / 0.9 / 0.7), contrast x0.8;
- ``fog``: albumentations fog at coefficient 0.5;
- ``rain``: drizzle, brightness x0.8, and a slight blur;
- ``snow``: snow at point 0.25 (bright patches over the lower image).

Every image of every condition has its own seed (``seed``, the condition, the image's
row), so the set is byte-identical wherever it is built (tested), and the labels are the
CamVid test labels, copied. Images are written as PNG: no second JPEG loss on top of
CamVid's.
"""

from __future__ import annotations

import os
import shutil
import zlib
from functools import partial
from pathlib import Path

import albumentations as A
import numpy as np
from PIL import Image

from semloc import __version__
from semloc.data.images import load_rgb
from semloc.data.readers import read_dataset
from semloc.errors import SemlocInputError
from semloc.io import claim_output_dir, write_json_atomic, write_with_atomic

CONDITIONS = ("night", "dusk", "fog", "rain", "snow")
MANIFEST = "camvid_c.json"
FOLDER = "a CamVid-C folder"  # what the output guard calls it


def _scale_channels(image: np.ndarray, factors: tuple[float, float, float], **_: object):
    scaled = image.astype(np.float32) * np.asarray(factors, dtype=np.float32)
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def _tint(red: float, green: float, blue: float) -> A.BasicTransform:
    """Multiply the three channels by fixed factors (a colour temperature)."""
    return A.Lambda(image=partial(_scale_channels, factors=(red, green, blue)), p=1.0)


def condition_steps(condition: str) -> list[A.BasicTransform]:
    """The fixed-strength albumentations steps of ``condition`` (module docstring)."""
    steps: dict[str, list[A.BasicTransform]] = {
        "night": [
            A.RandomGamma(gamma_limit=(150, 150), p=1.0),
            _tint(0.55, 0.6, 0.8),
            A.GaussNoise(std_range=(0.03, 0.03), p=1.0),
            A.GaussianBlur(blur_limit=(3, 3), p=1.0),
        ],
        "dusk": [
            A.RandomGamma(gamma_limit=(130, 130), p=1.0),
            _tint(1.1, 0.9, 0.7),
            A.RandomBrightnessContrast((0.0, 0.0), (-0.2, -0.2), p=1.0),
        ],
        "fog": [A.RandomFog(fog_coef_range=(0.5, 0.5), p=1.0)],
        "rain": [
            A.RandomRain(rain_type="drizzle", brightness_coefficient=0.8, p=1.0),
            A.GaussianBlur(blur_limit=(3, 3), p=1.0),
        ],
        "snow": [A.RandomSnow(snow_point_range=(0.25, 0.25), brightness_coeff=1.8, p=1.0)],
    }
    if condition not in steps:
        raise SemlocInputError(
            f"CamVid-C condition: one of {', '.join(CONDITIONS)}, got {condition!r}"
        )
    return steps[condition]


def image_seed(seed: int, condition: str, row: int) -> int:
    """The seed of one image of one condition: fixed by the set's ``seed``, the condition's
    name and the image's row, independent of the order in which images are made."""
    return zlib.crc32(f"{seed}/{condition}/{row}".encode()) & 0x7FFFFFFF


def corrupt(rgb: np.ndarray, condition: str, seed: int) -> np.ndarray:
    """``rgb`` (``(H, W, 3)`` uint8) under ``condition`` with the random draws of ``seed``."""
    steps = A.Compose(condition_steps(condition), seed=seed)
    return steps(image=np.ascontiguousarray(rgb, dtype=np.uint8))["image"]


def build_camvid_c(
    camvid: str | os.PathLike,
    out: str | os.PathLike,
    seed: int = 0,
    conditions: tuple[str, ...] = CONDITIONS,
) -> Path:
    """Write CamVid-C of the CamVid folder ``camvid`` (its ``test`` split) into ``out`` (a
    new or empty folder, or one this function made): one CamVid-layout folder per
    condition and ``camvid_c.json`` (conditions, seed, images, the semloc version)."""
    for condition in conditions:
        condition_steps(condition)  # a wrong name is refused before anything is written
    table = read_dataset(Path(camvid), format="camvid").select(split="test")
    if not len(table):
        raise SemlocInputError(f"{camvid}: no test images (expected test/ and testannot/)")
    out = Path(out)
    claim_output_dir(out, FOLDER)
    paths, labels = list(table.absolute("path")), list(table.absolute("label_path"))
    for condition in conditions:
        images, annotations = out / condition / "test", out / condition / "testannot"
        images.mkdir(parents=True, exist_ok=True)
        annotations.mkdir(parents=True, exist_ok=True)
        for row, (path, label) in enumerate(zip(paths, labels, strict=True)):
            stem = Path(path).stem
            changed = corrupt(load_rgb(path), condition, image_seed(seed, condition, row))
            write_with_atomic(images / f"{stem}.png", Image.fromarray(changed).save)
            shutil.copyfile(label, annotations / f"{stem}.png")
    manifest = {
        "conditions": list(conditions),
        "seed": seed,
        "images": len(paths),
        "source": str(camvid),
        "created_with": __version__,
    }
    write_json_atomic(out / MANIFEST, manifest)
    return out
