"""Reading images and label maps with errors that name the file.

One image-size policy: an image above :data:`MAX_PIXELS` is refused from its header,
before any pixel is decoded (a small PNG can claim 20000 x 20000 pixels, 1.2 GB as RGB).
PIL's own guard (``DecompressionBombWarning`` above ~89 Mpx, ``DecompressionBombError``
above twice that) fires inside ``Image.open``, before this check can run: it is caught
and reported as the same one-line error.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

import numpy as np
from PIL import Image, UnidentifiedImageError

from semloc.errors import SemlocInputError

MAX_PIXELS = 64_000_000
"""Largest image (width x height) read: far above a camera frame, while decoding one stays
bounded (192 MB as RGB)."""


def _too_large(path: Path, size: tuple[int, int] | None = None) -> SemlocInputError:
    claimed = f" of {size[0]} x {size[1]} pixels" if size else ""
    return SemlocInputError(
        f"{path}: image{claimed} is above the {MAX_PIXELS // 10**6} Mpx limit; not decoded"
    )


@contextmanager
def _reading(path: Path) -> Iterator[None]:
    """Pillow's errors inside the block as one line naming ``path``; its decompression-bomb
    warning is an error too."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            yield
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise _too_large(path) from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise SemlocInputError(f"{path}: corrupt or unreadable image ({exc})") from None


def _opened(path: Path) -> Image.Image:
    """The image at ``path`` opened lazily (its header read, no pixel decoded), refused above
    :data:`MAX_PIXELS`."""
    if not path.is_file():
        raise SemlocInputError(f"{path}: image file not found")
    with _reading(path):
        img = Image.open(path)
    if img.width * img.height > MAX_PIXELS:
        img.close()
        raise _too_large(path, img.size)
    return img


def open_image(path: str | Path) -> Image.Image:
    """The decoded image at ``path``, in its own mode, under the one size policy: refused from
    its header above :data:`MAX_PIXELS`, and a missing or corrupt file is one line."""
    path = Path(path)
    img = _opened(path)
    with _reading(path):
        img.load()
    return img


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of the image at ``path`` from its header alone, under the same
    policy as :func:`open_image`: a cheap check that a file is an image semloc will read
    (a truncated body is only found by decoding it)."""
    with _opened(Path(path)) as img:
        return img.size


def load_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB array of an image file."""
    return np.asarray(open_image(path).convert("RGB"))


def load_label(path: str | Path) -> np.ndarray:
    """(H, W) uint8 class-id map from a single-channel (or palette) PNG."""
    img = open_image(path)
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
