"""Writing a localizer bundle (layout in :mod:`semloc.zoo.localizer`): three model
bundles, the prior map of a dataset (descriptor stores, flat indexes, manifest,
thumbnails), the decision-level fusion's ``W`` and reference population chosen on the
validation queries, and the test queries' recall in ``metrics.json``.

``semloc map build`` (:mod:`semloc.zoo.mapbuild`) writes the same bundle from images
alone, with the map-side helpers here."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from semloc import __version__
from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter, store_files
from semloc.data.images import load_rgb
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic, write_with_atomic
from semloc.retrieval.index import DescriptorIndex, build_index
from semloc.retrieval.list_fusion.adaptive import fit_adaptive
from semloc.retrieval.list_fusion.rules import select_w
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, evaluate
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.search import SearchResult
from semloc.zoo.bundle import bundle_files, write_yaml, writing_bundle
from semloc.zoo.localizer import (
    LOCALIZER_FILE,
    LOCALIZER_FORMAT,
    METHODS,
    METRICS_FILE,
    REFERENCE_FILE,
    THUMB_COLUMNS,
    Localizer,
    adaptive_rule,
    describe_queries,
    read_reference,
)
from semloc.zoo.map_rows import MapRows
from semloc.zoo.model import SegmentationModel, ZooModel, load
from semloc.zoo.reranking import (
    STORE,
    BundleReranker,
    map_features,
    read_options,
    rerank_section,
)

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable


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
        "image_size": model.image_size and list(model.image_size),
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
    returns the ``map`` section of ``localizer.yaml``. (The map's local features, for
    re-ranking, are :func:`write_map_features`.)"""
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


def table_images(table: GeoImageTable) -> Iterator[np.ndarray]:
    """The table's images in row order, read one at a time, with a progress bar on stderr."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("local features", total=len(table))
        for path in table.paths():
            yield load_rgb(table.resolve(path))
            progress.advance(task)


def write_map_features(
    tmp: Path, database: GeoImageTable, options: RerankOptions, built: Path | None = None
) -> dict[str, Any]:
    """The map's local features (:data:`semloc.zoo.reranking.STORE`) in the bundle being
    written in ``tmp``: copied from ``built`` (a store already made of these images by
    these options, e.g. in ``map build``'s work folder), or extracted from the images;
    returns the ``rerank`` section of ``localizer.yaml``."""
    target = tmp / STORE
    if built is None:
        map_features(target, options, database.paths(), table_images(database))
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        for source, copy in zip(store_files(built), store_files(target), strict=True):
            shutil.copy2(source, copy)
    return rerank_section(options)


def localizer_spec(
    name: str,
    models: dict[str, ZooModel],
    fusion: dict[str, Any],
    map_section: dict[str, Any],
    source: dict[str, Any],
) -> dict[str, Any]:
    """The ``localizer.yaml`` of a bundle whose models lie in ``models/<role>/`` (and the
    input size of each one run at another size than its bundle's: ``image_sizes``)."""
    spec = {
        "format": LOCALIZER_FORMAT,
        "name": name,
        "models": {role: f"models/{role}" for role in models},
        "fusion": fusion,
        "map": map_section,
        "source": source,
        "created_with": f"semloc {__version__}",
    }
    sizes = {role: list(m.image_size) for role, m in models.items() if m.resized and m.image_size}
    return spec | ({"image_sizes": sizes} if sizes else {})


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
    reranker = None
    if "rerank" in spec:
        options = read_options(spec["rerank"], str(tmp / LOCALIZER_FILE), spec["fusion"]["k"])
        reranker = BundleReranker.load(tmp / STORE, options, database.paths())
    return Localizer(tmp, spec, models, indexes, MapRows.of(database), None, reranker)


def _test_metrics(
    localizer: Localizer, queries: GeoImageTable, descriptors: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Recall@1/5/10 and top-1 recall@25 m of every method, overall and per condition (and
    of the fused list re-ranked, in a bundle with local features)."""
    metrics = {}
    ns = [n for n in (1, 5, 10) if n <= localizer.k]
    found = localizer.search(descriptors)
    if localizer.reranker is not None:
        images = table_images(queries)  # the test queries' photographs, one at a time
        reranked, _, _ = localizer.reranker.rerank(found["fused"], images)
        found[f"fused+rerank-{localizer.reranker.options.matcher}"] = reranked
    for name, result in found.items():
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
    rerank: RerankOptions | None = None,
) -> Path:
    """Bundle a localizer: three model bundles (paths or card names) + the prior map of ``data``.

    The map is every database image of ``data`` (or of ``traversals``), described by the
    online path itself, so that map and query descriptors always agree. The geographic
    split of the LD model's training (its ``training.yaml``) gives the validation queries,
    on which ``W`` is chosen (:func:`semloc.retrieval.list_fusion.rules.select_w`) unless
    given, and whose top-``k`` lists become the fusion reference; the test queries are scored for
    ``metrics.json``. ``rule="adaptive"`` fits the query-adaptive weight model
    (:func:`semloc.retrieval.list_fusion.adaptive.fit_adaptive`) on the same validation
    lists instead.
    ``fusion_model`` (a fusion-network bundle on ``[SD || LD]``) switches to
    feature-level fusion. ``rerank`` stores the map's local features, so that the
    localizer re-ranks its fused list by inliers (:mod:`semloc.zoo.reranking`).
    """
    if rule not in ("eq3.6", "adaptive"):
        raise SemlocInputError(f"fusion rule must be eq3.6 or adaptive, got {rule!r}")
    from semloc.zoo.card_metrics import datamodule_for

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
        if rerank is not None:
            spec["rerank"] = write_map_features(tmp, database, rerank)
        localizer = bundle_localizer(tmp, spec, models, database)
        fits_on_val = fusion_model is None or localizer.reranker is not None
        val_descriptors = _describe_table(models, val) if fits_on_val else {}  # described once
        if fusion_model is None:
            val_found = localizer.search(val_descriptors)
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
            localizer.adaptive = adaptive_rule(spec["fusion"], str(tmp / LOCALIZER_FILE))
            localizer.reference = read_reference(tmp / REFERENCE_FILE)
        if localizer.reranker is not None:  # the mixed rule's w, on the validation queries
            val_fused = localizer.search(val_descriptors)["fused"]
            localizer.reranker, record = localizer.reranker.fitted_on(
                val_fused, table_images(val), val, database
            )
            spec["rerank"] = rerank_section(localizer.reranker.options) | record
        metrics = _test_metrics(localizer, test, _describe_table(models, test))
        write_json_atomic(tmp / METRICS_FILE, {"split": "test", "queries": len(test), **metrics})
        write_yaml(tmp / LOCALIZER_FILE, spec)
    return out
