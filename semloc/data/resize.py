"""The evaluation-time image transform without albumentations: resize, scale to [0, 1].

:func:`semloc.data.datasets.build_transform` without augmentation is ``A.Resize`` (cv2)
then ``A.ToFloat(255)`` and ``ToTensorV2``; :func:`input_tensor` does the same with cv2
alone, value for value (tests/test_zoo.py compares them), so inference
(``semloc localize``, the zoo models) does not import albumentations, which costs about
0.75 s of a cold start.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import torch
from torch import Tensor

Modality = Literal["rgb", "segmentation"]
# photographs bilinear; colour-coded masks nearest, so that no new colours appear
INTERPOLATION: dict[str, int] = {"rgb": cv2.INTER_LINEAR, "segmentation": cv2.INTER_NEAREST}


def input_tensor(image: np.ndarray, image_size: tuple[int, int], modality: Modality) -> Tensor:
    """``(3, H, W)`` float32 in [0, 1] of a ``uint8`` ``(h, w, 3)`` array at ``image_size``."""
    h, w = image_size
    resized = cv2.resize(image, (w, h), interpolation=INTERPOLATION[modality])
    return torch.from_numpy(
        np.ascontiguousarray((resized.astype(np.float32) / 255.0).transpose(2, 0, 1))
    )
