"""What semloc shows in TensorBoard and reads back from it.

- :func:`segmentation_panel`: each row an input image, the predicted classes and the
  ground truth, colour-coded with the CamVid palette (void black);
- :func:`retrieval_grid`: each row a query and its top matches, framed green (a positive,
  within the radius) or red (a wrong place);
- :func:`logged_scalars`: the scalars a Lightning ``TensorBoardLogger`` wrote, read back
  for model cards and benchmarks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from semloc.data.palette import colorize

GAP = 2  # white pixels between the three columns and between rows of a segmentation panel
GREEN = (40, 200, 60)
RED = (220, 40, 40)
GREY = (128, 128, 128)


def segmentation_panel(
    images: torch.Tensor, predictions: torch.Tensor, labels: torch.Tensor
) -> np.ndarray:
    """(H, W, 3) uint8: per image a row ``input | prediction | ground truth``.

    ``images`` (B, 3, h, w) float RGB in [0, 1]; ``predictions`` and ``labels``
    (B, h, w) class ids.
    """
    rows = []
    for image, pred, label in zip(images, predictions, labels, strict=True):
        rgb = (image.detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).round()
        tiles = [rgb.astype(np.uint8), colorize(pred.cpu().numpy()), colorize(label.cpu().numpy())]
        gap = np.full((rgb.shape[0], GAP, 3), 255, dtype=np.uint8)
        rows.append(np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], axis=1))
    spacer = np.full((GAP, rows[0].shape[1], 3), 255, dtype=np.uint8)
    out = [rows[0]]
    for row in rows[1:]:
        out += [spacer, row]
    return np.concatenate(out, axis=0)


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


def logged_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` of every scalar in the event files of ``run`` (all of
    them: no sampling), empty when the folder holds none."""
    if not any(Path(run).glob("events.out.tfevents.*")):
        return {}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: [(e.step, float(e.value)) for e in events.Scalars(tag)]
        for tag in events.Tags()["scalars"]
    }
