"""Local features of one image at the matching size: what every extractor returns.

An extractor resizes the image to the re-ranking size (``RerankOptions.size``, not the
global network's input size) and returns its keypoints and descriptors. Its
:meth:`~Extractor.identity` is written into the map's local-feature store, so a store made
by other settings (another extractor, keypoint count, size or weights) is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from semloc.errors import SemlocInputError
from semloc.retrieval.keypoint_detection import DESCRIPTOR_DIM, Method, detect_keypoints


@dataclass(frozen=True)
class LocalFeatures:
    """``points`` ``(n, 2)`` float32 pixel ``(x, y)`` in the matching image, and their
    ``(n, dim)`` descriptors (float32, or packed uint8 bits for ORB)."""

    points: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


class Extractor(Protocol):
    """Keypoints and descriptors of an RGB image, resized to the matching size first."""

    @property
    def dim(self) -> int:
        """Descriptor length (bytes for ORB's packed bits)."""
        ...

    def __call__(self, rgb: np.ndarray) -> LocalFeatures: ...

    def identity(self) -> dict[str, Any]:
        """What made the features (JSON data): equal identities give equal features."""
        ...

    def from_stored(self, points: np.ndarray, descriptors: np.ndarray) -> LocalFeatures:
        """Features read back from a store's float16 rows, in this extractor's dtypes."""
        ...


def matching_image(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``rgb`` (``(H, W, 3)`` uint8) resized to ``size`` = ``(height, width)``: bilinear when
    enlarging (SPED's thumbnails), area averaging when shrinking."""
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3:
        raise SemlocInputError(f"expected an (H, W, 3) RGB image, got shape {image.shape}")
    height, width = size
    if image.shape[:2] == (height, width):
        return np.ascontiguousarray(image, dtype=np.uint8)
    shrinking = image.shape[0] * image.shape[1] > height * width
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image.astype(np.uint8), (width, height), interpolation=interpolation)


@dataclass(frozen=True)
class OpenCVExtractor:
    """OpenCV SIFT or ORB keypoints (:func:`~semloc.retrieval.keypoints.detect_keypoints`)."""

    method: Method
    max_keypoints: int
    size: tuple[int, int]

    @property
    def dim(self) -> int:
        return DESCRIPTOR_DIM[self.method]

    def __call__(self, rgb: np.ndarray) -> LocalFeatures:
        image = matching_image(rgb, self.size)
        points, descriptors = detect_keypoints(image, self.method, self.max_keypoints)
        return LocalFeatures(points, descriptors)

    def identity(self) -> dict[str, Any]:
        return {
            "extractor": self.method,
            "opencv": cv2.__version__,
            "max_keypoints": self.max_keypoints,
            "size": list(self.size),
        }

    def from_stored(self, points: np.ndarray, descriptors: np.ndarray) -> LocalFeatures:
        dtype = np.float32 if self.method == "sift" else np.uint8
        return LocalFeatures(points, descriptors.astype(dtype))
