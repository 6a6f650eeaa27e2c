"""The online localizer: a query image -> where it was taken, from a localizer bundle.
(Writing such a bundle is :mod:`semloc.zoo.localizer_export`.)

The full online path of the thesis (Fig. 3.1): segment the query (DeepLabV3+), describe
it twice (LD: NetVLAD on the photograph; SD: NetVLAD on the colour-coded segmentation),
search both descriptors in the prior map's faiss indexes, and fuse the two top-``K``
lists, at decision level (Eq. 3.6, :func:`semloc.retrieval.list_fusion.rules.fuse`,
weight ``W``) or at feature level (a Hybrid-VL_FL fusion network on ``[SD || LD]`` with its
own index). The estimate is the position of the best fused match.

Eq. 3.6 normalises each method's distances over *all* queries. A single online query
has no such population, so the bundle keeps the validation queries' top-``K`` lists of
both methods (the same lists ``W`` was chosen on) as the reference population: each
query is fused together with them and its own row is kept. A query's result therefore
never depends on the other images localized in the same call. Many images are read,
described and searched :data:`BATCH_SIZE` at a time, so memory does not grow with their
number. A bundle built from images alone (``semloc map build``, :mod:`semloc.zoo.mapbuild`)
has no queries: its reference population is a sample of map images, each searched with
itself excluded (``fusion.reference_queries`` says which), and its ``metrics.json`` holds
no recall.

Layout of a localizer bundle (written atomically)::

    localizer.yaml                what is where, fusion settings, map traversals
    models/segmentation|ld|sd/    model bundles (models/fusion/ for feature-level fusion)
    map/manifest.csv              GeoImageTable of the prior map (its images are not shipped)
    map/<method>.npy/.json        database descriptor stores (ld, sd, fused)
    map/<method>-index/           faiss indexes of those stores
    map/thumbnails.jpg            small copies of the map images, for --viz
    fusion_reference.npz          reference top-K lists (decision-level fusion)
    metrics.json                  recall of LD, SD and the hybrid on the test queries
                                  (map build: map counts and timings, "queries": 0)
    SHA256SUMS
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np
from torch import Tensor

from semloc.data.images import load_rgb
from semloc.errors import (
    IMAGE_SIDES,
    IMAGE_SIZE,
    TEXT,
    Check,
    SemlocInputError,
    check_fields,
    field_value,
    integer,
    list_of,
    number,
    one_of,
)
from semloc.retrieval.index import DescriptorIndex
from semloc.retrieval.list_fusion.adaptive import AdaptiveFusion
from semloc.retrieval.list_fusion.rules import fuse
from semloc.retrieval.method_registry import LOCALIZER_LISTS, localizer_fused_name
from semloc.retrieval.search import SearchResult
from semloc.zoo.bundle import read_yaml, verify_bundle
from semloc.zoo.cards import resolve_bundle
from semloc.zoo.map_rows import MapRows
from semloc.zoo.model import SegmentationModel, ZooModel, load_model_bundle
from semloc.zoo.preprocess import ImageInput, image_arrays, image_chunks
from semloc.zoo.reranking import BundleReranker, Verified, read_options
from semloc.zoo.semantic import BATCH_SIZE, describe_semantic_batch

if TYPE_CHECKING:  # at run time only where a whole table is used: pandas costs a cold start
    from semloc.data.table import GeoImageTable

LOCALIZER_FORMAT = "semloc-zoo-localizer/1"
LOCALIZER_FILE, REFERENCE_FILE, METRICS_FILE = (
    "localizer.yaml",
    "fusion_reference.npz",
    "metrics.json",
)
SPEC_KEYS = ("format", "name", "models", "fusion", "map")  # and "rerank", when re-ranked
METHODS = ("ld", "sd")
THUMB_COLUMNS = 32


@dataclass(frozen=True)
class Match:
    """One database image of the map: its row, path, position and distance to the query."""

    index: int
    path: str
    lat: float
    lon: float
    distance: float
    inliers: int | None = None

    def as_dict(self) -> dict[str, Any]:
        """``{"path", "lat", "lon", "distance"}``, and ``"inliers"`` for a re-ranked match."""
        out = {"path": self.path, "lat": self.lat, "lon": self.lon, "distance": self.distance}
        return out if self.inliers is None else out | {"inliers": self.inliers}


@dataclass(frozen=True)
class Localization:
    """Where one query was taken: the best match's position, the top matches, and each
    method's own candidates (the top-``K`` lists by their names in
    :mod:`semloc.retrieval.method_registry`: ``ld_netvlad``, ``sd_netvlad`` and ``hybrid_dl`` or
    ``hybrid_fl``). In a bundle with local features the matches are the fused list
    re-ranked by inliers (each match's ``inliers``; ``verified``: the chosen image's
    verified matches), which ``candidates`` holds as ``<fused>+rerank-<matcher>``."""

    lat: float
    lon: float
    matches: list[Match]
    candidates: dict[str, list[Match]] = field(default_factory=dict)
    verified: Verified | None = None

    def as_dict(self, candidates: bool = False) -> dict[str, Any]:
        """``{"lat", "lon", "matches": [{"path", "lat", "lon", "distance"}, ...]}``; re-ranked,
        also ``"inliers"`` (of the chosen image), ``"reranked_by"`` and each match's inliers."""
        out: dict[str, Any] = {
            "lat": self.lat,
            "lon": self.lon,
            "matches": [m.as_dict() for m in self.matches],
        }
        if self.verified is not None:
            out |= {"inliers": self.verified.inliers, "reranked_by": self.verified.matcher}
        if candidates:
            out["candidates"] = {
                method: [m.as_dict() for m in found] for method, found in self.candidates.items()
            }
        return out


# ------------------------------------------------------------------------- describing
def _describe_batch(
    segmenter: ZooModel,
    ld: ZooModel,
    sd: ZooModel,
    images: ImageInput,
    fusion: ZooModel | None,
) -> dict[str, np.ndarray]:
    """The descriptors of one batch of images (see :func:`describe_queries`); the SD branch
    is :func:`~semloc.zoo.semantic.describe_semantic_batch` on the same photographs."""
    photos = images if isinstance(images, Tensor) else image_arrays(images, "rgb")
    semantic = describe_semantic_batch(segmenter, sd, photos)
    out = {"ld": ld.describe(photos).numpy(), "sd": semantic}
    if fusion is not None:
        out["fused"] = fusion.describe(np.concatenate([out["sd"], out["ld"]], axis=1)).numpy()
    return out


def describe_queries(
    segmenter: ZooModel,
    ld: ZooModel,
    sd: ZooModel,
    images: ImageInput | Iterable[ImageInput],
    fusion: ZooModel | None = None,
    batch_size: int = BATCH_SIZE,
) -> dict[str, np.ndarray]:
    """``{"ld", "sd"[, "fused"]}`` descriptors ``(B, D)`` of images: LD on the photographs,
    SD on their colour-coded segmentations (:func:`~semloc.zoo.semantic.describe_semantic`),
    the fusion network on ``[SD || LD]``.

    The images (any iterable of them, a generator of paths too) are read, segmented and
    described ``batch_size`` at a time (:func:`~semloc.zoo.preprocess.image_chunks`): only
    the descriptors of all of them are held together.
    """
    chunks = [
        _describe_batch(segmenter, ld, sd, batch, fusion)
        for batch in image_chunks(images, batch_size)
    ]
    return {name: np.concatenate([c[name] for c in chunks]) for name in chunks[0]}


def _inside(folder: Path, relative: object, where: Path) -> Path:
    """``folder / relative``, refused when the path given in ``where`` leaves the bundle."""
    rel = PurePosixPath(str(relative))
    if not isinstance(relative, str) or not relative or rel.is_absolute() or ".." in rel.parts:
        raise SemlocInputError(f"{where}: path {relative!r} must be a path inside the bundle")
    return folder / rel


def spec_checks(spec: dict[str, Any]) -> dict[str, Check]:
    """The field checks of a ``localizer.yaml`` (dotted name -> check): the fusion method,
    list length ``K`` >= 1 (at most the map's rows, checked once the map is read), Eq. 3.6
    weight ``W`` in [0, 1] for decision-level fusion, thumbnail size."""
    checks: dict[str, Check] = {
        "name": TEXT,
        "fusion.method": one_of("decision", "feature"),
        "fusion.k": integer(1),
        "map.thumbnails.file": TEXT,
        "map.thumbnails.size": list_of(integer(1, IMAGE_SIDES[1]), 2),
    }
    if field_value(spec, "fusion.method") == "decision":
        checks["fusion.w"] = number(0, 1)
    return checks


def _check_index(index: DescriptorIndex, model: ZooModel, where: Path) -> None:
    """Refuse an index built from another model's (or another dimension's, or another
    input size's, when the index records it) descriptors."""
    if index.dim != model.descriptor_dim or index.meta.get("model_hash") != model.weights_sha256:
        raise SemlocInputError(
            f"{where}: index built for {index.meta.get('model_id')} ({index.dim}-d, weights "
            f"{str(index.meta.get('model_hash'))[:12]}), not for {model.name} "
            f"({model.descriptor_dim}-d, weights {model.weights_sha256[:12]})"
        )
    size = index.meta.get("image_size")
    if size is not None and model.image_size is not None and tuple(size) != model.image_size:
        raise SemlocInputError(
            f"{where}: index built from {size[0]}x{size[1]} images, the model runs at "
            f"{model.image_size[0]}x{model.image_size[1]}"
        )


def _resized(models: dict[str, ZooModel], sizes: object, where: Path) -> dict[str, ZooModel]:
    """The models ``image_sizes`` (``{role: [H, W]}``) runs at another input size."""
    if not isinstance(sizes, dict) or not set(sizes) <= set(models):
        raise SemlocInputError(f"{where}: image_sizes must map roles of models to [H, W]")
    check_fields({"image_sizes": sizes}, {f"image_sizes.{r}": IMAGE_SIZE for r in sizes}, where)
    return {role: models[role].at_size(tuple(size)) for role, size in sizes.items()}


class Localizer:
    """A loaded localizer bundle (see the module docstring); :meth:`localize` a query."""

    def __init__(
        self,
        folder: Path,
        spec: dict[str, Any],
        models: dict[str, ZooModel],
        indexes: dict[str, DescriptorIndex],
        map_rows: MapRows,
        reference: dict[str, SearchResult] | None,
        reranker: BundleReranker | None = None,
    ) -> None:
        self.folder, self.spec = folder, spec
        self.models, self.indexes, self.map_rows = models, indexes, map_rows
        self.reference, self.reranker = reference, reranker
        self.k = int(spec["fusion"]["k"])
        self.adaptive = adaptive_rule(spec["fusion"], str(folder / LOCALIZER_FILE))
        self._thumbnails: np.ndarray | None = None

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, bundle: str | os.PathLike, zoo: str | os.PathLike | None = None) -> Localizer:
        """Verify every checksum of the bundle (models included), then load it."""
        folder = resolve_bundle(bundle, zoo)
        verify_bundle(folder, required=(LOCALIZER_FILE,))
        where = folder / LOCALIZER_FILE
        spec = read_yaml(where, "localizer description", SPEC_KEYS)
        if spec["format"] != LOCALIZER_FORMAT:
            raise SemlocInputError(f"{where}: format {spec['format']!r}, not {LOCALIZER_FORMAT!r}")
        check_fields(spec, spec_checks(spec), where)
        feature = spec["fusion"].get("method") == "feature"
        roles = {"segmentation", *METHODS} | ({"fusion"} if feature else set())
        methods = set(METHODS) | ({"fused"} if feature else set())
        if set(spec["models"]) != roles or set(spec["map"]["indexes"]) != methods:
            raise SemlocInputError(
                f"{where}: needs the models {sorted(roles)} and the indexes {sorted(methods)}"
            )
        models = {
            role: load_model_bundle(_inside(folder, rel, where), verify=False)
            for role, rel in spec["models"].items()
        }
        models |= _resized(models, spec.get("image_sizes") or {}, where)
        if not isinstance(models["segmentation"], SegmentationModel):
            raise SemlocInputError(f"{where}: models.segmentation is not a segmentation bundle")
        indexes = {}
        for method, rel in spec["map"]["indexes"].items():
            index_dir = _inside(folder, rel, where)
            indexes[method] = DescriptorIndex.load(index_dir)
            model = models["fusion" if method == "fused" else method]
            _check_index(indexes[method], model, index_dir)
        rows = MapRows.read(_inside(folder, spec["map"]["table"], where))
        check_fields(spec, {"fusion.k": integer(1, len(rows))}, where)
        for method, index in indexes.items():
            if index.meta["paths"] != rows.paths:
                raise SemlocInputError(f"{where}: the {method} index rows are not the map's rows")
        reference = None
        if spec["fusion"]["method"] == "decision":
            reference = read_reference(_inside(folder, spec["fusion"]["reference"], where))
        reranker = None
        if "rerank" in spec:
            options = read_options(spec["rerank"], str(where), int(spec["fusion"]["k"]))
            store = _inside(folder, spec["rerank"].get("store"), where)
            reranker = BundleReranker.load(store, options, rows.paths)
        return cls(folder, spec, models, indexes, rows, reference, reranker)

    @property
    def table(self) -> GeoImageTable:
        """The map's whole :class:`~semloc.data.table.GeoImageTable` (read on first use)."""
        return self.map_rows.table()

    # ---------------------------------------------------------------- inference
    def describe(
        self, images: ImageInput | Iterable[ImageInput], batch_size: int = BATCH_SIZE
    ) -> dict[str, np.ndarray]:
        """The query descriptors of every method, ``batch_size`` images at a time (see
        :func:`describe_queries`)."""
        m = self.models
        return describe_queries(
            m["segmentation"], m["ld"], m["sd"], images, m.get("fusion"), batch_size
        )

    def search(self, descriptors: dict[str, np.ndarray]) -> dict[str, SearchResult]:
        """Top-``K`` lists of each method and the fused list, one row per query."""
        found = {name: self.indexes[name].search(d, k=self.k) for name, d in descriptors.items()}
        if self.reference is not None:
            found["fused"] = self.fuse(found["sd"], found["ld"])
        return found

    def fuse(self, sd: SearchResult, ld: SearchResult) -> SearchResult:
        """Eq. 3.6 (or the query-adaptive rule) for each query row, normalised together
        with the reference population."""
        ref, w = self.reference, float(self.spec["fusion"]["w"])
        assert ref is not None, "decision-level fusion reads a reference population"
        rows = []
        for i in range(len(sd.indices)):
            both = [
                SearchResult(
                    np.concatenate([ref[name].indices, mine.indices[i : i + 1]]),
                    np.concatenate([ref[name].distances, mine.distances[i : i + 1]]),
                )
                for name, mine in (("sd", sd), ("ld", ld))
            ]
            if self.adaptive is None:
                fused = fuse(both[0], both[1], w)
            else:
                fused = self.adaptive.fuse(both[0], both[1])
            rows.append((fused.indices[-1], fused.distances[-1]))
        return SearchResult(np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]))

    def _matches(self, result: SearchResult, row: int, k: int) -> list[Match]:
        rows = self.map_rows
        return [
            Match(int(j), rows.paths[j], float(rows.lat[j]), float(rows.lon[j]), float(d))
            for j, d in zip(result.indices[row, :k], result.distances[row, :k], strict=True)
        ]

    def localize_many(
        self, images: ImageInput | Iterable[ImageInput], k: int = 5, batch_size: int = BATCH_SIZE
    ) -> list[Localization]:
        """One :class:`Localization` per image, with its top ``k`` (<= ``K``) matches.

        The images are read, described (and re-ranked) ``batch_size`` at a time, so that
        localizing many of them holds one batch of images in memory, not all of them.
        """
        if not 1 <= k <= self.k:
            raise SemlocInputError(f"k={k} must be between 1 and the bundle's list length {self.k}")
        out = []
        for batch in image_chunks(images, batch_size):
            photos = batch if isinstance(batch, Tensor) else image_arrays(batch, "rgb")
            out += self._localize_batch(photos, self.search(self.describe(photos, batch_size)), k)
        return out

    def _localize_batch(
        self, photos: Tensor | list[np.ndarray], found: dict[str, SearchResult], k: int
    ) -> list[Localization]:
        names = LOCALIZER_LISTS | {"fused": self.fused_name}
        reranked = None
        if self.reranker is not None:
            reranked = self.reranker.rerank(found["fused"], _rgb_bytes(photos))
        out = []
        for row in range(len(photos)):
            candidates = {names[key]: self._matches(r, row, self.k) for key, r in found.items()}
            best, verified = candidates[self.fused_name], None
            if reranked is not None:
                result, inliers, verified_rows = reranked
                best = _reordered(best, result.indices[row], inliers[row])
                candidates[f"{self.fused_name}+rerank-{verified_rows[row].matcher}"] = best
                verified = verified_rows[row]
            out.append(Localization(best[0].lat, best[0].lon, best[:k], candidates, verified))
        return out

    @property
    def fused_name(self) -> str:
        """The registry name of the fused list (``hybrid_dl`` or ``hybrid_fl``)."""
        fusion = self.spec["fusion"]
        return localizer_fused_name(fusion["method"] == "feature", fusion.get("rule", "eq3.6"))

    def localize(self, image: ImageInput, k: int = 5) -> Localization:
        """Where one image (a path, PIL image, array or ``(3, H, W)`` tensor) was taken."""
        results = self.localize_many(image, k=k)
        if len(results) != 1:
            raise SemlocInputError(f"localize takes one image, got {len(results)}: localize_many")
        return results[0]

    def thumbnail(self, index: int) -> np.ndarray:
        """The ``(h, w, 3)`` thumbnail of map row ``index`` (for drawing matches)."""
        if self._thumbnails is None:
            path = _inside(self.folder, self.spec["map"]["thumbnails"]["file"], self.folder)
            self._thumbnails = load_rgb(path)
        h, w = self.spec["map"]["thumbnails"]["size"]
        r, c = divmod(index, THUMB_COLUMNS)
        return self._thumbnails[r * h : (r + 1) * h, c * w : (c + 1) * w]


def adaptive_rule(fusion: dict[str, Any], where: str) -> AdaptiveFusion | None:
    """The query-adaptive model of a decision-level bundle whose ``rule`` is ``adaptive``
    (validated shapes and values), None for Eq. 3.6 and feature-level fusion."""
    rule = fusion.get("rule", "eq3.6")
    if fusion.get("method") != "decision" or rule == "eq3.6":
        return None
    if rule != "adaptive":
        raise SemlocInputError(f"{where}: fusion.rule must be eq3.6 or adaptive, got {rule!r}")
    return AdaptiveFusion.from_dict(fusion.get("adaptive") or {}, where=f"{where}: fusion.adaptive")


def read_reference(path: Path) -> dict[str, SearchResult]:
    """The reference population of a decision-level bundle (the LD and SD top-``K`` lists
    Eq. 3.6 normalises a query's distances with), or a one-line error naming ``path``."""
    try:
        with np.load(path, allow_pickle=False) as arrays:
            return {
                m: SearchResult(arrays[f"{m}_indices"], arrays[f"{m}_distances"]) for m in METHODS
            }
    except (OSError, ValueError, KeyError) as exc:
        raise SemlocInputError(f"{path}: unreadable fusion reference ({exc})") from None


def _rgb_bytes(photos: Tensor | list[np.ndarray]) -> list[np.ndarray]:
    """Photographs as ``(H, W, 3)`` uint8 arrays for local features (a float
    ``(B, 3, H, W)`` tensor in ``[0, 1]`` is scaled to bytes)."""
    if isinstance(photos, Tensor):
        scaled = (photos.detach().cpu().float().clamp(0, 1) * 255).round().byte()
        return list(scaled.permute(0, 2, 3, 1).numpy())
    return photos


def _reordered(matches: list[Match], order: np.ndarray, inliers: np.ndarray) -> list[Match]:
    """``matches`` (one fused list, keeping their fused distances) in the re-ranked row
    order ``order``, the first ``len(inliers)`` with their inlier counts."""
    by_row = {m.index: m for m in matches}
    head = [replace(by_row[int(j)], inliers=int(n)) for j, n in zip(order, inliers, strict=False)]
    return head + [by_row[int(j)] for j in order[len(inliers) : len(matches)]]
