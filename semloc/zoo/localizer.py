"""The online localizer: a query image -> where it was taken, from a localizer bundle.

The full online path of the thesis (Fig. 3.1): segment the query (DeepLabV3+), describe
it twice (LD: NetVLAD on the photograph; SD: NetVLAD on the colour-coded segmentation),
search both descriptors in the prior map's faiss indexes, and fuse the two top-``K``
lists, at decision level (Eq. 3.6, :func:`semloc.retrieval.hybrid.fuse`, weight ``W``) or at
feature level (a Hybrid-VL_FL fusion network on ``[SD || LD]`` with its own index). The
estimate is the position of the best fused match.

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
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image
from torch import Tensor

from semloc import __version__
from semloc.data.images import load_rgb
from semloc.descriptors.store import DescriptorStore, DescriptorStoreWriter
from semloc.errors import (
    IMAGE_SIDES,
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
from semloc.io import write_json_atomic, write_with_atomic
from semloc.retrieval.adaptive import AdaptiveFusion, fit_adaptive
from semloc.retrieval.hybrid import fuse, select_w
from semloc.retrieval.index import DescriptorIndex, build_index
from semloc.retrieval.methods import LOCALIZER_LISTS, localizer_fused_name
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, evaluate
from semloc.retrieval.search import SearchResult
from semloc.zoo.bundle import (
    bundle_files,
    read_yaml,
    verify_bundle,
    write_yaml,
    writing_bundle,
)
from semloc.zoo.cards import resolve_bundle
from semloc.zoo.map_rows import MapRows
from semloc.zoo.model import SegmentationModel, ZooModel, load, load_model_bundle
from semloc.zoo.preprocess import ImageInput, image_arrays, image_chunks
from semloc.zoo.semantic import BATCH_SIZE, describe_semantic_batch

if TYPE_CHECKING:  # at run time only where a whole table is used: pandas costs a cold start
    from semloc.data.table import GeoImageTable

LOCALIZER_FORMAT = "semloc-zoo-localizer/1"
LOCALIZER_FILE, REFERENCE_FILE, METRICS_FILE = (
    "localizer.yaml",
    "fusion_reference.npz",
    "metrics.json",
)
SPEC_KEYS = ("format", "name", "models", "fusion", "map")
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

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "lat": self.lat, "lon": self.lon, "distance": self.distance}


@dataclass(frozen=True)
class Localization:
    """Where one query was taken: the best fused match's position, the top matches, and
    each method's own candidates (the top-``K`` lists by their names in
    :mod:`semloc.retrieval.methods`: ``ld_netvlad``, ``sd_netvlad`` and ``hybrid_dl`` or
    ``hybrid_fl``)."""

    lat: float
    lon: float
    matches: list[Match]
    candidates: dict[str, list[Match]] = field(default_factory=dict)

    def as_dict(self, candidates: bool = False) -> dict[str, Any]:
        """``{"lat", "lon", "matches": [{"path", "lat", "lon", "distance"}, ...]}``."""
        out: dict[str, Any] = {
            "lat": self.lat,
            "lon": self.lon,
            "matches": [m.as_dict() for m in self.matches],
        }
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
    """Refuse an index built from another model's (or another dimension's) descriptors."""
    if index.dim != model.descriptor_dim or index.meta.get("model_hash") != model.weights_sha256:
        raise SemlocInputError(
            f"{where}: index built for {index.meta.get('model_id')} ({index.dim}-d, weights "
            f"{str(index.meta.get('model_hash'))[:12]}), not for {model.name} "
            f"({model.descriptor_dim}-d, weights {model.weights_sha256[:12]})"
        )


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
    ) -> None:
        self.folder, self.spec = folder, spec
        self.models, self.indexes, self.map_rows = models, indexes, map_rows
        self.reference = reference
        self.k = int(spec["fusion"]["k"])
        self.adaptive = _adaptive_rule(spec["fusion"], str(folder / LOCALIZER_FILE))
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
            reference = _read_reference(_inside(folder, spec["fusion"]["reference"], where))
        return cls(folder, spec, models, indexes, rows, reference)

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
        """One :class:`Localization` per image, with its top ``k`` (<= ``K``) fused matches.

        The images are read and described ``batch_size`` at a time, so that localizing
        many of them holds one batch of images in memory, not all of them.
        """
        if not 1 <= k <= self.k:
            raise SemlocInputError(f"k={k} must be between 1 and the bundle's list length {self.k}")
        found = self.search(self.describe(images, batch_size))
        names = LOCALIZER_LISTS | {"fused": self.fused_name}
        out = []
        for row in range(len(found["fused"].indices)):
            candidates = {names[key]: self._matches(r, row, self.k) for key, r in found.items()}
            best = candidates[self.fused_name][0]
            out.append(
                Localization(best.lat, best.lon, candidates[self.fused_name][:k], candidates)
            )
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


def _adaptive_rule(fusion: dict[str, Any], where: str) -> AdaptiveFusion | None:
    """The query-adaptive model of a decision-level bundle whose ``rule`` is ``adaptive``
    (validated shapes and values), None for Eq. 3.6 and feature-level fusion."""
    rule = fusion.get("rule", "eq3.6")
    if fusion.get("method") != "decision" or rule == "eq3.6":
        return None
    if rule != "adaptive":
        raise SemlocInputError(f"{where}: fusion.rule must be eq3.6 or adaptive, got {rule!r}")
    return AdaptiveFusion.from_dict(fusion.get("adaptive") or {}, where=f"{where}: fusion.adaptive")


def _read_reference(path: Path) -> dict[str, SearchResult]:
    try:
        with np.load(path, allow_pickle=False) as arrays:
            return {
                m: SearchResult(arrays[f"{m}_indices"], arrays[f"{m}_distances"]) for m in METHODS
            }
    except (OSError, ValueError, KeyError) as exc:
        raise SemlocInputError(f"{path}: unreadable fusion reference ({exc})") from None


# -------------------------------------------------------------------------- building
def _describe_table(models: dict[str, ZooModel], table: GeoImageTable) -> dict[str, np.ndarray]:
    """Descriptors of every row of ``table`` (images read from its folder), batch by batch."""
    paths = [table.resolve(p) for p in table.paths()]
    return describe_queries(
        models["segmentation"], models["ld"], models["sd"], paths, models.get("fusion")
    )


def map_store_meta(model: ZooModel, table: GeoImageTable) -> dict[str, Any]:
    """The sidecar fields of a store of ``model``'s descriptors of ``table``'s rows: what
    :class:`Localizer.load` checks an index against (model name and weights hash)."""
    return {
        "model_id": model.name,
        "model_hash": model.weights_sha256,
        "modality": model.modality,
        "traversal": table.traversals,
        "paths": table.paths(),
        "normalisation": model.spec["descriptor"].get("normalisation", "none"),
    }


def _write_map(
    tmp: Path, models: dict[str, ZooModel], table: GeoImageTable, descriptors: dict[str, np.ndarray]
) -> dict[str, str]:
    """Stores and flat indexes of the map descriptors; returns ``method -> index folder``."""
    indexes = {}
    for name, vectors in descriptors.items():
        meta = map_store_meta(models["fusion" if name == "fused" else name], table)
        with DescriptorStoreWriter(tmp / "map" / name, len(vectors), vectors.shape[1], meta) as w:
            w.write(vectors)
        build_index(DescriptorStore.open(tmp / "map" / name)).save(tmp / "map" / f"{name}-index")
        indexes[name] = f"map/{name}-index"
    return indexes


def _write_thumbnails(table: GeoImageTable, target: Path, height: int) -> list[int]:
    """A JPEG atlas of the map images, ``THUMB_COLUMNS`` per row; returns the (h, w) size."""
    first = load_rgb(table.resolve(table.paths()[0]))
    size = (height, max(1, round(height * first.shape[1] / first.shape[0])))
    rows = -(-len(table) // THUMB_COLUMNS)
    atlas = Image.new("RGB", (size[1] * THUMB_COLUMNS, size[0] * rows))
    for i, path in enumerate(table.paths()):
        thumb = Image.fromarray(load_rgb(table.resolve(path))).resize(
            size[::-1], Image.Resampling.BILINEAR
        )
        r, c = divmod(i, THUMB_COLUMNS)
        atlas.paste(thumb, (c * size[1], r * size[0]))
    write_with_atomic(target, lambda p: atlas.save(p, quality=85))
    return list(size)


def _copy_bundle(source: Path, target: Path) -> None:
    """Copy a model bundle file by file: ``shutil.copytree`` gathers every failure into one
    ``shutil.Error`` without an errno, so that a full disk would be a traceback instead of
    the one line of :func:`semloc.io.space_checked`."""
    for name in sorted(bundle_files(source)):
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source / name, target / name)


def write_prior_map(
    tmp: Path,
    models: dict[str, ZooModel],
    database: GeoImageTable,
    descriptors: dict[str, np.ndarray],
    thumbnail_height: int,
) -> dict[str, Any]:
    """The prior map part of a bundle being written in ``tmp``: the model bundles copied to
    ``models/<role>/``, the map's descriptor stores, flat indexes, manifest and thumbnails;
    returns the ``map`` section of ``localizer.yaml``."""
    for role, model in models.items():
        _copy_bundle(model.path, tmp / "models" / role)
    indexes = _write_map(tmp, models, database, descriptors)
    database.save(tmp / "map" / "manifest.csv")
    thumb_size = _write_thumbnails(database, tmp / "map" / "thumbnails.jpg", thumbnail_height)
    return {
        "table": "map/manifest.csv",
        "traversals": database.traversals,
        "count": len(database),
        "indexes": indexes,
        "thumbnails": {"file": "map/thumbnails.jpg", "size": thumb_size},
    }


def localizer_spec(
    name: str,
    models: dict[str, ZooModel],
    fusion: dict[str, Any],
    map_section: dict[str, Any],
    source: dict[str, Any],
) -> dict[str, Any]:
    """The ``localizer.yaml`` of a bundle whose models lie in ``models/<role>/``."""
    return {
        "format": LOCALIZER_FORMAT,
        "name": name,
        "models": {role: f"models/{role}" for role in models},
        "fusion": fusion,
        "map": map_section,
        "source": source,
        "created_with": f"semloc {__version__}",
    }


def decision_fusion(w: float, k: int, reference_queries: str) -> dict[str, Any]:
    """The ``fusion`` section of an Eq. 3.6 bundle whose reference population (the top-``k``
    lists of ``reference_queries``, described in words) is in :data:`REFERENCE_FILE`."""
    return {
        "method": "decision",
        "w": float(w),
        "k": k,
        "reference": REFERENCE_FILE,
        "reference_queries": reference_queries,
    }


def save_reference(tmp: Path, found: dict[str, SearchResult]) -> None:
    """Write the reference population (the LD and SD top-``K`` lists) of a bundle in ``tmp``."""
    parts = ("indices", "distances")
    arrays = {f"{m}_{part}": getattr(found[m], part) for m in METHODS for part in parts}
    np.savez(tmp / REFERENCE_FILE, **arrays)


def bundle_localizer(
    tmp: Path, spec: dict[str, Any], models: dict[str, ZooModel], database: GeoImageTable
) -> Localizer:
    """A :class:`Localizer` over the bundle being written in ``tmp`` (its indexes loaded
    back), without a reference population yet."""
    indexes = {m: DescriptorIndex.load(tmp / rel) for m, rel in spec["map"]["indexes"].items()}
    return Localizer(tmp, spec, models, indexes, MapRows.of(database), None)


def _test_metrics(
    localizer: Localizer, queries: GeoImageTable, descriptors: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Recall@1/5/10 and top-1 recall@25 m of every method, overall and per condition."""
    metrics = {}
    ns = [n for n in (1, 5, 10) if n <= localizer.k]
    for name, result in localizer.search(descriptors).items():
        scores = evaluate(result.indices, queries, localizer.table, ns=ns, ds=(DEFAULT_RADIUS_M,))
        metrics[name] = {
            "recall@N": scores["recall@N"],
            "top1_recall@25m": scores["top1_recall@D"][DEFAULT_RADIUS_M],
            "per_condition": {c: v["recall@N"] for c, v in scores["per_condition"].items()},
        }
    return metrics


def export_localizer(
    segmentation: str | os.PathLike,
    ld: str | os.PathLike,
    sd: str | os.PathLike,
    data: str | os.PathLike,
    out: str | os.PathLike,
    *,
    traversals: Sequence[str] | None = None,
    w: float | None = None,
    fusion_model: str | os.PathLike | None = None,
    rule: str = "eq3.6",
    k: int = 10,
    name: str | None = None,
    thumbnail_height: int = 48,
) -> Path:
    """Bundle a localizer: three model bundles (paths or card names) + the prior map of ``data``.

    The map is every database image of ``data`` (or of ``traversals``), described by the
    online path itself, so that map and query descriptors always agree. The geographic
    split of the LD model's training (its ``training.yaml``) gives the validation queries,
    on which ``W`` is chosen (:func:`semloc.retrieval.hybrid.select_w`) unless given, and whose
    top-``k`` lists become the fusion reference; the test queries are scored for
    ``metrics.json``. ``rule="adaptive"`` fits the query-adaptive weight model
    (:func:`semloc.retrieval.adaptive.fit_adaptive`) on the same validation lists instead.
    ``fusion_model`` (a fusion-network bundle on ``[SD || LD]``) switches to
    feature-level fusion.
    """
    if rule not in ("eq3.6", "adaptive"):
        raise SemlocInputError(f"fusion rule must be eq3.6 or adaptive, got {rule!r}")
    from semloc.zoo.evaluate import datamodule_for

    models = {"segmentation": load(segmentation), "ld": load(ld), "sd": load(sd)}
    if fusion_model is not None:
        models["fusion"] = load(fusion_model)
    if not isinstance(models["segmentation"], SegmentationModel):
        raise SemlocInputError(f"{segmentation}: not a segmentation bundle")
    datamodule = datamodule_for(models["ld"], data)
    table = datamodule.load_table()
    database = table.select(role="database", traversal=traversals)
    val, test = (table.select(role="query", split=s) for s in ("val", "test"))
    out = Path(out)
    with writing_bundle(out) as tmp:
        map_section = write_prior_map(
            tmp, models, database, _describe_table(models, database), thumbnail_height
        )
        source = {"data": str(data), "split": "as the LD model's training"}
        fusion = {"method": "feature", "k": k}
        spec = localizer_spec(name or out.name, models, fusion, map_section, source)
        localizer = bundle_localizer(tmp, spec, models, database)
        if fusion_model is None:
            val_found = localizer.search(_describe_table(models, val))
            adaptive = None
            if rule == "adaptive":
                weights, _ = fit_adaptive(val_found["sd"], val_found["ld"], val, database)
                w, adaptive = weights.fixed_w, weights.to_dict()
            elif w is None:
                w, _ = select_w(val_found["sd"], val_found["ld"], val, database)
            save_reference(tmp, val_found)
            spec["fusion"] = decision_fusion(w, k, f"{len(val)} validation queries")
            if adaptive is not None:
                spec["fusion"] |= {"rule": "adaptive", "adaptive": adaptive}
            localizer.adaptive = _adaptive_rule(spec["fusion"], str(tmp / LOCALIZER_FILE))
            localizer.reference = _read_reference(tmp / REFERENCE_FILE)
        metrics = _test_metrics(localizer, test, _describe_table(models, test))
        write_json_atomic(tmp / METRICS_FILE, {"split": "test", "queries": len(test), **metrics})
        write_yaml(tmp / LOCALIZER_FILE, spec)
    return out
