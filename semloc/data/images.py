"""Reading images and label maps with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from semloc.errors import SemlocInputError


def _open(path: str | Path) -> Image.Image:
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: image file not found")
    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise SemlocInputError(f"{path}: corrupt or unreadable image ({exc})") from None
    return img


def load_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB array of an image file."""
    return np.asarray(_open(path).convert("RGB"))


def load_label(path: str | Path) -> np.ndarray:
    """(H, W) uint8 class-id map from a single-channel (or palette) PNG."""
    img = _open(path)
    if img.mode not in ("L", "P", "I", "I;16"):
        raise SemlocInputError(
            f"{path}: label map must be a single-channel image of class ids, got mode {img.mode}"
        )
    return np.asarray(img).astype(np.uint8)
