"""Trivial appearance baseline: tiny grey thumbnails compared by cosine similarity.

It measures how much of a place's identity survives in raw appearance; SynthTown's
difficulty benchmark uses it to show that night and snow defeat appearance while
semantics survive. Thumbnails are mean-centred and L2-normalised, so the squared L2
distance is 2 − 2·cosine and any L2 search ranks by cosine.
"""

from __future__ import annotations

import numpy as np
from PIL import Image


def grey_thumbnail(rgb: np.ndarray, size: tuple[int, int] = (32, 24)) -> np.ndarray:
    """(W·H,) float32 descriptor of one (H, W, 3) uint8 image; ``size`` is (W, H)."""
    small = Image.fromarray(rgb).convert("L").resize(size, Image.Resampling.BOX)
    v = np.asarray(small, dtype=np.float32).ravel()
    v = v - v.mean()
    norm = np.linalg.norm(v)
    return v / norm if norm > 0 else v
