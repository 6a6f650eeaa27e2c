"""A picture of segmentation results: each row an input image, the predicted classes
and the ground truth, colour-coded with the CamVid palette (void black)."""

from __future__ import annotations

import numpy as np
import torch

from semloc.data.palette import colorize

GAP = 2  # white pixels between the three columns and between rows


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
