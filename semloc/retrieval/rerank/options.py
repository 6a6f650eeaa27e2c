"""The settings of re-ranking, checked in one line before any image is read."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from semloc.errors import (
    IMAGE_SIZE,
    SemlocInputError,
    check_fields,
    integer,
    number,
    one_of,
    optional,
)

MATCHERS = ("sift", "orb", "lightglue")
LIGHTGLUE_FEATURES = ("aliked", "disk")
GEOMETRIES = ("homography", "fundamental")
RULES = ("inliers", "mixed")
SEMANTIC_MODES = ("none", "filter", "static", "fitted")
MAX_KEYPOINTS = (8, 8192)


@dataclass(frozen=True)
class RerankOptions:
    """How the top ``k`` candidates are re-ranked.

    - ``matcher``: ``sift`` or ``orb`` (OpenCV keypoints, mutual nearest neighbours with
      Lowe's ``ratio`` test) or ``lightglue`` (``features``: ALIKED or DISK keypoints,
      matched by their LightGlue network);
    - ``k``: candidates re-ranked (the rest of the list keeps its order after them);
    - ``max_keypoints``: keypoints per image (the strongest);
    - ``size``: ``(height, width)`` every image is resized to for matching, independent
      of the global network's input size (SPED's 100x74 thumbnails need upscaling);
    - ``geometry``: the model MAGSAC verifies, ``homography`` or ``fundamental``
      matrix, with an inlier ``threshold`` in pixels of the matching image;
    - ``rule``: a candidate's score, ``inliers`` (the count) or ``mixed`` (inliers and
      the global similarity, weighted by ``w``: given, or None to fit it on
      validation queries, :func:`semloc.retrieval.rerank.rules.fit_w`);
    - ``semantic``: ``none`` (plain), or how the endpoints' classes weigh a match
      (:mod:`semloc.retrieval.rerank.semantic`): ``filter``, ``static`` or ``fitted``.
    """

    matcher: str = "sift"
    k: int = 10
    max_keypoints: int = 512
    size: tuple[int, int] = (240, 320)
    geometry: str = "homography"
    threshold: float = 3.0
    rule: str = "inliers"
    w: float | None = None
    ratio: float = 0.8
    features: str = "aliked"
    semantic: str = "none"

    def check(self) -> RerankOptions:
        """Raise a one-line :class:`~semloc.errors.SemlocInputError` naming the first bad
        field (``rerank.<field>: expected ..., got ...``); return the options."""
        checks = {
            "matcher": one_of(*MATCHERS),
            "k": integer(1),
            "max_keypoints": integer(*MAX_KEYPOINTS),
            "size": IMAGE_SIZE,
            "geometry": one_of(*GEOMETRIES),
            "threshold": number(0.1, 100.0),
            "rule": one_of(*RULES),
            "w": optional(number(0.0, 1.0)),
            "ratio": number(0.1, 1.0),
            "features": one_of(*LIGHTGLUE_FEATURES),
            "semantic": one_of(*SEMANTIC_MODES),
        }
        check_fields(asdict(self), checks, prefix="rerank.")
        return self


def cli_options(
    matcher: str | None, k: int | None, width: int, default_k: int, what: str
) -> RerankOptions | None:
    """The checked options of ``--rerank MATCHER [--rerank-k K]`` (None without
    ``--rerank``): ``K`` is ``default_k`` unless given, and at most ``width``, the length
    of the lists it re-ranks (``what`` names them in the error)."""
    if matcher is None:
        if k is not None:
            raise SemlocInputError("--rerank-k: give --rerank MATCHER too")
        return None
    options = RerankOptions(matcher=matcher, k=default_k if k is None else k).check()
    if options.k > width:
        raise SemlocInputError(f"--rerank-k: at most {what} ({width}), got {options.k}")
    return options
