"""Geometric verification: how many matches one homography or fundamental matrix explains.

OpenCV's USAC with MAGSAC++ scoring (``cv2.USAC_MAGSAC``) fits the model to the matched
positions; the count of its inliers is the evidence that the candidate shows the query's
place (matches on the wrong place rarely agree on one geometry). A homography suits a
fixed camera or a distant scene (SPED's webcams), a fundamental matrix any rigid scene
seen from two viewpoints; it needs 8 matches, a homography 4, and fewer give 0 inliers.
"""

from __future__ import annotations

import cv2
import numpy as np

MIN_MATCHES = {"homography": 4, "fundamental": 8}
CONFIDENCE = 0.999
MAX_ITERATIONS = 2000


def inlier_mask(
    points0: np.ndarray, points1: np.ndarray, geometry: str, threshold: float
) -> np.ndarray:
    """``(s,)`` bool: which of the ``(s, 2)`` matched positions are inliers of the MAGSAC
    ``geometry`` (``homography`` | ``fundamental``), ``threshold`` in pixels; all False
    when it cannot be fitted."""
    none = np.zeros(len(points0), dtype=bool)
    if len(points0) < MIN_MATCHES[geometry]:
        return none
    p0 = np.ascontiguousarray(points0, dtype=np.float64)
    p1 = np.ascontiguousarray(points1, dtype=np.float64)
    if geometry == "homography":
        model, mask = cv2.findHomography(
            p0, p1, cv2.USAC_MAGSAC, threshold, maxIters=MAX_ITERATIONS, confidence=CONFIDENCE
        )
    else:
        model, mask = cv2.findFundamentalMat(
            p0, p1, cv2.USAC_MAGSAC, threshold, CONFIDENCE, MAX_ITERATIONS
        )
    if model is None or mask is None:
        return none
    return np.asarray(mask, dtype=bool).reshape(-1)


def count_inliers(points0: np.ndarray, points1: np.ndarray, geometry: str, threshold: float) -> int:
    """The number of :func:`inlier_mask`'s inliers."""
    return int(np.count_nonzero(inlier_mask(points0, points1, geometry, threshold)))
