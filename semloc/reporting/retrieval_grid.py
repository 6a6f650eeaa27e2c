"""A picture of retrieval results: each row a query and its top matches, framed
green (a positive, within the radius) or red (a wrong place)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from PIL import Image

GREEN = (40, 200, 60)
RED = (220, 40, 40)
GREY = (128, 128, 128)


def _tile(
    image: np.ndarray, size: tuple[int, int], colour: tuple[int, int, int], border: int
) -> np.ndarray:
    w, h = size
    tile = np.asarray(Image.fromarray(image).resize((w, h), Image.Resampling.BILINEAR))
    framed = np.empty((h + 2 * border, w + 2 * border, 3), dtype=np.uint8)
    framed[:] = colour
    framed[border : border + h, border : border + w] = tile
    return framed


def retrieval_grid(
    read_query: Callable[[int], np.ndarray],
    read_database: Callable[[int], np.ndarray],
    queries: Sequence[int] | np.ndarray,
    ranked: np.ndarray,
    is_positive: np.ndarray,
    size: tuple[int, int] = (96, 72),
    border: int = 3,
) -> np.ndarray:
    """(H, W, 3) uint8 grid: per query row, the query (grey frame) then its ranked matches."""
    rows = []
    for q in queries:
        tiles = [_tile(read_query(q), size, GREY, border)]
        for j, db in enumerate(ranked[q]):
            tiles.append(
                _tile(read_database(int(db)), size, GREEN if is_positive[q, j] else RED, border)
            )
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)
