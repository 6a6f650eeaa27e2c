"""SIFT and ORB keypoints of one image: positions and descriptors (OpenCV).

What the thesis's keypoint-vote baseline (:mod:`semloc.retrieval.keypoints`) and
re-ranking's OpenCV extractors (:mod:`semloc.retrieval.rerank.extractors`) both detect.
It needs OpenCV and numpy only, so that the online localizer, which re-ranks, does not
import the table layer (pandas) through the baseline.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from semloc.errors import SemlocInputError

Method = Literal["sift", "orb"]
METHODS = ("sift", "orb")
DESCRIPTOR_DIM = {"sift": 128, "orb": 32}  # floats for SIFT, bytes (256 bits) for ORB
DEFAULT_MAX_KEYPOINTS = 500
# ORB's default 31-pixel patch and border leave few keypoints on 160x120 images.
ORB_PATCH_SIZE = 15


def _grey(rgb: np.ndarray) -> np.ndarray:
    """uint8 grey image of an (H, W, 3) RGB or (H, W) grey array."""
    img = np.asarray(rgb)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    elif img.ndim != 2:
        raise SemlocInputError(f"expected an (H, W, 3) RGB or (H, W) grey image, got {img.shape}")
    return np.ascontiguousarray(img, dtype=np.uint8)


def _detector(method: Method, max_keypoints: int) -> cv2.Feature2D:
    if method == "sift":
        return cv2.SIFT.create(nfeatures=max_keypoints)
    return cv2.ORB.create(
        nfeatures=max_keypoints, edgeThreshold=ORB_PATCH_SIZE, patchSize=ORB_PATCH_SIZE
    )


def check_method(method: str, max_keypoints: int) -> None:
    if method not in METHODS:
        raise SemlocInputError(f"method must be one of {'|'.join(METHODS)}, got {method!r}")
    if max_keypoints < 1:
        raise SemlocInputError(f"max_keypoints must be >= 1, got {max_keypoints}")


def detect_keypoints(
    rgb: np.ndarray, method: Method = "sift", max_keypoints: int = DEFAULT_MAX_KEYPOINTS
) -> tuple[np.ndarray, np.ndarray]:
    """``(points, descriptors)`` of one image's keypoints, strongest responses first.

    ``points`` is ``(n, 2)`` float32 pixel ``(x, y)``; ``descriptors`` as
    :func:`extract_keypoints` returns them. Re-ranking (:mod:`semloc.retrieval.rerank`)
    needs the positions for geometric verification; vote counting does not.
    """
    check_method(method, max_keypoints)
    keypoints, desc = _detector(method, max_keypoints).detectAndCompute(_grey(rgb), None)
    dtype = np.float32 if method == "sift" else np.uint8
    if desc is None or not keypoints:
        return np.empty((0, 2), np.float32), np.empty((0, DESCRIPTOR_DIM[method]), dtype=dtype)
    order = np.argsort([-kp.response for kp in keypoints], kind="stable")[:max_keypoints]
    points = np.array([keypoints[i].pt for i in order], dtype=np.float32).reshape(-1, 2)
    return points, np.ascontiguousarray(desc[order], dtype=dtype)


def extract_keypoints(
    rgb: np.ndarray, method: Method = "sift", max_keypoints: int = DEFAULT_MAX_KEYPOINTS
) -> np.ndarray:
    """Local descriptors of one image's keypoints (thesis Section 3.3.1, SIFT/ORB for SURF).

    Returns ``(n, 128)`` float32 for SIFT or ``(n, 32)`` uint8 (packed 256-bit) for
    ORB, ``n <= max_keypoints`` (strongest responses first); ``n = 0`` for an image
    without keypoints, e.g. a flat one. Deterministic for a given image.
    """
    return detect_keypoints(rgb, method, max_keypoints)[1]
