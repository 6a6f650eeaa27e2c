"""Reading images and label maps with errors that name the file."""

from __future__ import annotations

from pathlib import Path, PurePosixPath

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


def mirrored_key(path: str | Path, root: Path | None) -> PurePosixPath:
    """Where an output derived from image ``path`` lives relative to an output folder.

    The path with suffix ``.png``, as a relative POSIX path: relative paths are kept;
    absolute ones are taken relative to ``root`` when under it, else relative to the
    filesystem root, so that the key never escapes the output folder. Both the writers
    of per-image outputs (predicted masks) and their readers use it, so they agree.
    """
    p = Path(path)
    if p.is_absolute():
        if root is not None and p.is_relative_to(root.resolve()):
            p = p.relative_to(root.resolve())
        else:
            p = p.relative_to(p.anchor)
    return PurePosixPath(p.as_posix()).with_suffix(".png")
