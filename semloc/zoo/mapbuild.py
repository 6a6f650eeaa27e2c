"""``semloc map build``: a localizer bundle from a user's own geo-tagged images, no training.

:func:`~semloc.zoo.localizer_export.export_localizer` needs a dataset with validation queries (to
choose ``W``) and test queries (to score the bundle). A folder of geo-tagged photographs has
neither; :func:`build_map` makes a normal localizer bundle from the photographs alone (the
layout of :mod:`semloc.zoo.localizer`, which :meth:`Localizer.load` and ``semloc localize``
read unchanged):

- **The map**: every image of a photo folder (positions from the one CSV manifest in it,
  ``@``-convention file names, or EXIF GPS tags), or the ``database`` rows (all rows when
  there are none) of any dataset a reader reads. Every map image needs a position.
  Everything is checked before the first image is described: the output folder, ``K``,
  the models and their modalities, every image's position and header, and whether the map
  is large enough for a centroid refit.
- **Descriptors**: by the online path itself (:func:`~semloc.zoo.localizer.describe_queries`),
  so that map and query descriptors agree, chunk by chunk into resumable descriptor stores
  in the work folder ``<out>.partial/``. A run stopped by SIGINT or SIGTERM (or by a
  corrupt image) continues after its last written chunk when rerun with the same
  arguments. The stores' metadata holds the models' weights hashes, the segmenter's (SD),
  the image paths and every image's size and modification time, so a rerun with other
  models or changed images starts over instead of reusing stale rows. The bundle is written
  atomically; the work folder is removed once it is in place. The work folder holds
  semloc's marker file (:data:`~semloc.io.OUTPUT_MARKER`): a ``<out>.partial`` without it
  is the user's, and is refused rather than resumed or deleted.
- **Reference population**: Eq. 3.6 normalises distances over a population of queries, and
  a map has none. A seeded sample of up to :data:`REFERENCE_QUERIES` map images stands in
  for them: each is searched in the map with **itself excluded** (``K + 1`` neighbours
  searched, its own row dropped), so that the population's distances are those of a query
  near, not at, a map image. ``K`` is therefore at most the map size minus one.
- **W**: the one given, or :data:`DEFAULT_W`, the thesis's best value (Section 4.6: W =
  0.1-0.2 were best; see :func:`~semloc.retrieval.list_fusion.rules.fuse`), as there are
  no validation queries to choose it on; ``localizer.yaml`` records which (``fusion.w_source``).
- **metrics.json**: no queries, so no recall: ``"queries": 0``, the map's counts, the
  reference population's size and the timings of the run.
- **Centroids** (``fit_centroids``, and always for a model whose NetVLAD is uninitialised):
  k-means on local features of the map's photographs (LD) or of their colour-coded masks
  (SD) (:func:`~semloc.models.netvlad.sample_local_features`,
  :func:`~semloc.models.netvlad.kmeans_centroids`, :meth:`NetVLAD.initialise`), and the
  refitted model, exported and loaded back, is the bundle's model. faiss wants
  :data:`POINTS_PER_CENTROID` training points per centroid, so ``K`` is lowered to what the
  map's features allow (``localizer.yaml``: ``centroids.<role>.num_clusters: {from, to}``),
  and a map too small for :data:`MIN_CLUSTERS` centroids is refused. A model with a PCA
  projection cannot be refitted: its PCA was fitted on descriptors of the old centroids.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from rich.console import Console
from rich.progress import MofNCompleteColumn, Progress
from torch import Tensor

from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter, is_complete_store
from semloc.data.images import image_size
from semloc.data.readers import detect_format, read_dataset
from semloc.data.readers.common import IMAGE_EXTENSIONS
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import OUTPUT_MARKER, claim_output_dir, guard_output, write_json_atomic
from semloc.models.netvlad import (
    NetVLAD,
    PlaceRecognitionNet,
    kmeans_centroids,
    sample_local_features,
)
from semloc.retrieval.index import DescriptorIndex
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.search import SearchResult
from semloc.signals import Interrupted, handling_stop_signals
from semloc.zoo.bundle import SUMS_FILE, check_bundle_target, plain, write_yaml, writing_bundle
from semloc.zoo.export import export_network
from semloc.zoo.localizer import LOCALIZER_FILE, METHODS, METRICS_FILE, describe_queries
from semloc.zoo.localizer_export import (
    bundle_localizer,
    decision_fusion,
    localizer_spec,
    map_store_meta,
    save_reference,
    table_images,
    write_map_features,
    write_prior_map,
)
from semloc.zoo.model import SegmentationModel, ZooModel, load, load_model_bundle
from semloc.zoo.preprocess import image_arrays, image_chunks
from semloc.zoo.reranking import map_features
from semloc.zoo.semantic import BATCH_SIZE, colour_coded_masks

DEFAULT_W = 0.1
"""Eq. 3.6 weight without validation queries: the thesis's best (Section 4.6)."""
REFERENCE_QUERIES = 200
"""Most map images searched as the reference population (seeded sample)."""
POINTS_PER_CENTROID = 39
"""faiss k-means's minimum of training points per centroid (it warns below)."""
MIN_CLUSTERS = 2
"""Fewest NetVLAD centroids: one centroid has no soft assignment (and no alpha)."""
CENTROID_FEATURES_PER_IMAGE, CENTROID_IMAGES = 100, 500
"""Local features drawn per image and images used at most, as in the reference NetVLAD
clustering step (50,000 features)."""
SEED = 0
WORK_SUFFIX = ".partial"
WORK_FOLDER = "map build's work folder"
"""What the guard calls ``<out>.partial``: semloc's only with :data:`~semloc.io.OUTPUT_MARKER`
inside, since a finished build deletes it (a user's folder of that name is refused)."""
PHOTO_FORMATS = ("utm-filenames", "exif-gps")
"""Readers of a bare photo folder (besides a CSV manifest in it)."""
MODALITIES = {"ld": "rgb", "sd": "segmentation"}

ChunkHook = Callable[[int, int], None]
"""Called after each described chunk with ``(rows done, rows in the map)``."""


# ------------------------------------------------------------------------- the map's rows
def _photo_table(folder: Path) -> GeoImageTable:
    """The photo folder as a table: its CSV manifest, or its ``@``-named or EXIF-tagged
    images; every image directly in the folder must be a row."""
    if not folder.is_dir():
        raise SemlocInputError(f"{folder}: image folder not found")
    manifests = sorted(folder.glob("*.csv"))
    if len(manifests) > 1:
        raise SemlocInputError(
            f"{folder}: several CSV files ({', '.join(m.name for m in manifests)}); "
            "pass the one with the positions as --data FILE.csv"
        )
    if manifests:
        table = read_dataset(manifests[0], "csv")
    else:
        try:
            found = detect_format(folder)
        except SemlocInputError:
            found = "exif-gps"  # no layout: its reader names the first image without GPS tags
        if found not in PHOTO_FORMATS:
            raise SemlocInputError(f"{folder}: a {found} dataset, not a photo folder: use --data")
        table = read_dataset(folder, found)
    listed = {table.resolve(p).resolve() for p in table.paths()}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() in IMAGE_EXTENSIONS and path.resolve() not in listed:
            raise SemlocInputError(f"{path}: no position (not in {table.source})")
    return table


def read_map_table(
    images: str | os.PathLike | None = None,
    data: str | os.PathLike | None = None,
    format: str | None = None,
) -> GeoImageTable:
    """The map's rows: every image of the photo folder ``images``, or the ``database`` rows
    of the dataset ``data`` (read as ``format``, detected when None; all rows when it has
    no database rows). Every row must have a position: otherwise an error naming the file."""
    if images is not None and data is None:
        if format is not None:
            raise SemlocInputError("map build: --format goes with --data, not --images")
        table = _photo_table(Path(images))
    elif data is not None and images is None:
        table = read_dataset(Path(data), format)
        if table.is_database().any():
            table = table.subset(table.is_database())
    else:
        raise SemlocInputError("map build: give --images DIR or --data DIR (one of them)")
    missing = np.isnan(table.latlon()).any(axis=1)
    if missing.any():
        path = table.resolve(table.paths()[int(np.argmax(missing))])
        raise SemlocInputError(f"{path}: no position (lat/lon) in {table.source}")
    return table


def images_fingerprint(table: GeoImageTable) -> str:
    """sha256 of every row's path, file size and modification time: what tells a rerun that
    the images are those its partial stores were described from."""
    digest = hashlib.sha256()
    for path in table.paths():
        stat = table.resolve(path).stat()
        digest.update(f"{path}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()


# ---------------------------------------------------------------------------- the models
def _netvlad_net(model: ZooModel) -> PlaceRecognitionNet:
    return cast(PlaceRecognitionNet, model.net)


def load_map_models(
    segmenter: str | os.PathLike, ld: str | os.PathLike, sd: str | os.PathLike
) -> dict[str, ZooModel]:
    """The segmentation, LD and SD models (cards or bundle folders), checked: a segmentation
    bundle, and NetVLAD networks on RGB photographs (LD) and colour-coded masks (SD)."""
    models = {"segmentation": load(segmenter), "ld": load(ld), "sd": load(sd)}
    if not isinstance(models["segmentation"], SegmentationModel):
        task = models["segmentation"].task
        raise SemlocInputError(f"{segmenter}: --segmenter needs a segmentation bundle, not {task}")
    for role, modality in MODALITIES.items():
        model = models[role]
        if not isinstance(model.net, PlaceRecognitionNet) or model.modality != modality:
            raise SemlocInputError(
                f"{model.path}: --{role} needs a NetVLAD model on {modality} input, got a "
                f"{model.task} model on {model.modality} input"
            )
    return models


# ------------------------------------------------------------------------- the centroids
@dataclass(frozen=True)
class CentroidFit:
    """A NetVLAD centroid refit on the map: why, on which map rows, with how many local
    features per image, and ``K`` before and after adapting it to the features."""

    role: str
    reason: str
    rows: list[int]
    per_image: int
    k_from: int
    k_to: int

    def record(self) -> dict[str, Any]:
        """What ``localizer.yaml`` says of it (``centroids.<role>``)."""
        return {
            "reason": self.reason,
            "images": len(self.rows),
            "features": len(self.rows) * self.per_image,
            "num_clusters": {"from": self.k_from, "to": self.k_to},
        }


def _positions(model: ZooModel) -> int:
    """Positions of the backbone's feature map at the model's input size: the local
    features one image gives."""
    size = model.image_size
    assert size is not None, "a place-recognition model has an input size"
    with torch.no_grad():
        maps = _netvlad_net(model).backbone(torch.zeros(1, 3, *size))
    return int(maps.shape[-2] * maps.shape[-1])


def _spread(n: int, most: int) -> list[int]:
    """At most ``most`` rows of ``n``, evenly spread over them (all when ``n <= most``)."""
    return sorted({int(r) for r in np.linspace(0, n - 1, min(n, most)).round()})


def _centroid_fit(role: str, model: ZooModel, n_images: int, reason: str) -> CentroidFit:
    """The refit of ``model``'s centroids on a map of ``n_images``, ``K`` lowered to
    ``features // POINTS_PER_CENTROID``; refused for a model with a PCA projection and for
    a map too small for :data:`MIN_CLUSTERS` centroids."""
    net = _netvlad_net(model)
    if net.projection is not None:
        raise SemlocInputError(
            f"{model.path}: cannot refit its NetVLAD centroids ({reason}): its PCA projection "
            "was fitted on descriptors of the current ones; use a model without PCA"
        )
    per_image = min(CENTROID_FEATURES_PER_IMAGE, _positions(model))
    rows = _spread(n_images, CENTROID_IMAGES)
    features = len(rows) * per_image
    k_to = min(net.netvlad.num_clusters, features // POINTS_PER_CENTROID)
    if k_to < MIN_CLUSTERS:
        need = -(-MIN_CLUSTERS * POINTS_PER_CENTROID // per_image)
        raise SemlocInputError(
            f"map too small to fit the {role.upper()} NetVLAD centroids: {n_images} images "
            f"give {features} local features ({per_image} each); k-means needs "
            f"{POINTS_PER_CENTROID} per centroid and NetVLAD at least {MIN_CLUSTERS} "
            f"centroids, so at least {need} images"
        )
    return CentroidFit(role, reason, rows, per_image, net.netvlad.num_clusters, k_to)


def plan_centroid_fits(
    models: dict[str, ZooModel], n_images: int, fit: bool
) -> dict[str, CentroidFit]:
    """The refits to run (see :func:`_centroid_fit`): every NetVLAD model's with ``fit``,
    and always those of models whose centroids are uninitialised (random)."""
    plans = {}
    for role in METHODS:
        if not bool(_netvlad_net(models[role]).netvlad.initialised):
            plans[role] = _centroid_fit(role, models[role], n_images, "uninitialised centroids")
        elif fit:
            plans[role] = _centroid_fit(role, models[role], n_images, "--fit-centroids")
    return plans


def _model_inputs(
    role: str, models: dict[str, ZooModel], paths: Sequence[Path]
) -> Iterator[Tensor]:
    """The images as input batches of the ``role`` model: the photographs (LD) or their
    colour-coded masks (SD), prepared as the model prepares its input."""
    for chunk in image_chunks(list(paths), BATCH_SIZE):
        photos = image_arrays(chunk, "rgb")
        inputs = photos if role == "ld" else colour_coded_masks(models["segmentation"], photos)
        yield models[role].preprocess(inputs)


def _reusable(folder: Path, record: dict[str, Any]) -> ZooModel | None:
    """The refitted model an earlier run of the same build left in ``folder``, else None."""
    if not (folder / SUMS_FILE).is_file():
        return None
    try:
        model = load_model_bundle(folder)
    except SemlocInputError:
        return None
    return model if model.spec["source"].get("centroids_refitted") == plain(record) else None


def refit_centroids(
    plan: CentroidFit,
    models: dict[str, ZooModel],
    paths: Sequence[Path],
    folder: Path,
    identity: dict[str, str],
) -> ZooModel:
    """The ``plan.role`` model with its NetVLAD centroids refitted on the map images
    ``paths`` (``K = plan.k_to``), exported to ``folder`` with the source model's weight
    dtype and loaded back, as the bundle will load it. A refit of the same model, images
    and ``K`` that an interrupted run left there is reused."""
    model = models[plan.role]
    record = {"of": model.name, "weights_sha256": model.weights_sha256, **identity}
    record |= plan.record() | {"seed": SEED}
    reused = _reusable(folder, record)
    if reused is not None:
        return reused
    net = _netvlad_net(model)
    chosen = [paths[row] for row in plan.rows]
    batches = _model_inputs(plan.role, models, chosen)
    features = sample_local_features(
        net.backbone, batches, per_image=plan.per_image, max_images=len(chosen), seed=SEED
    )
    netvlad = NetVLAD(plan.k_to, dim=net.netvlad.dim, normalize_input=net.netvlad.normalize_input)
    netvlad.initialise(kmeans_centroids(features, plan.k_to, seed=SEED), features)
    export_network(
        PlaceRecognitionNet(net.backbone, netvlad),
        folder,
        name=f"{model.name}-refit",
        modality=model.modality,
        image_size=model.image_size,
        training=model.training_config,
        source={"centroids_refitted": record},
        dtype=str(model.spec["weights"].get("dtype", "float32")),
    )
    return load_model_bundle(folder)


# ------------------------------------------------------------------------ the descriptors
def _progress_bar(show: bool) -> Progress:
    return Progress(
        *Progress.get_default_columns(),
        MofNCompleteColumn(),
        console=Console(stderr=True),
        disable=not show,
    )


def describe_map(
    models: dict[str, ZooModel],
    table: GeoImageTable,
    work: Path,
    identity: dict[str, dict[str, str]],
    batch_size: int = BATCH_SIZE,
    progress: bool = True,
    on_chunk: ChunkHook | None = None,
) -> tuple[dict[str, DescriptorStore], int]:
    """The LD and SD stores of the map rows in ``work`` and how many rows this call
    described: written ``batch_size`` rows at a time by resumable writers (their metadata:
    :func:`map_store_meta` + ``identity[method]``), continuing after the rows an earlier,
    interrupted call with the same metadata wrote; a complete store is kept as it is."""
    paths = [table.resolve(p) for p in table.paths()]
    metas = {m: map_store_meta(models[m], table) | identity[m] for m in METHODS}
    dims = {m: models[m].descriptor_dim for m in METHODS}
    todo = [m for m in METHODS if not is_complete_store(work / m, dims[m], metas[m])]
    with ExitStack() as stack:
        writers = {
            m: stack.enter_context(
                DescriptorStoreWriter(work / m, len(paths), dims[m], metas[m], resume=True)
            )
            for m in todo
        }
        start = min((w.rows_done for w in writers.values()), default=len(paths))
        bar = stack.enter_context(_progress_bar(progress))
        task = bar.add_task("describe", total=len(paths), completed=start)
        for begin in range(start, len(paths), batch_size):
            chunk = paths[begin : begin + batch_size]
            found = describe_queries(
                models["segmentation"], models["ld"], models["sd"], chunk, batch_size=batch_size
            )
            for method, writer in writers.items():  # a writer may be ahead of the other
                writer.write(found[method][writer.rows_done - begin :])
            bar.update(task, completed=begin + len(chunk))
            if on_chunk is not None:
                on_chunk(begin + len(chunk), len(paths))
    return {m: DescriptorStore.open(work / m) for m in METHODS}, len(paths) - start


# -------------------------------------------------------------------------- the reference
def _without_self(found: SearchResult, rows: np.ndarray) -> SearchResult:
    """Each list without its query's own map row (or its last entry, when ties with
    duplicates of the image pushed the row out of the list): one entry shorter."""
    own = found.indices == rows[:, None]
    own[~own.any(axis=1), -1] = True
    shape = (len(rows), found.indices.shape[1] - 1)
    return SearchResult(found.indices[~own].reshape(shape), found.distances[~own].reshape(shape))


def self_excluded_reference(
    indexes: dict[str, DescriptorIndex],
    stores: dict[str, DescriptorStore],
    k: int,
    size: int = REFERENCE_QUERIES,
    seed: int = SEED,
) -> dict[str, SearchResult]:
    """The LD and SD top-``k`` lists of a seeded sample of ``size`` map rows (all rows of a
    smaller map) searched in the map, each with its own row excluded."""
    n = len(stores["ld"])
    rows = np.sort(np.random.default_rng(seed).choice(n, size=min(n, size), replace=False))
    return {
        m: _without_self(indexes[m].search(stores[m].vectors[rows], k=k + 1), rows) for m in METHODS
    }


# ------------------------------------------------------------------------------ building
def _stopping_resumably(work: Path) -> AbstractContextManager[None]:
    """Within the block SIGINT and SIGTERM raise :class:`Interrupted` naming ``work``, so the
    descriptor writers record their rows on the way out and the command ends with one line
    and exit code 130 / 143; a rerun resumes from ``work``."""

    def stop(signum: signal.Signals) -> None:
        raise Interrupted(signum, saved=work)

    return handling_stop_signals(stop)


@dataclass(frozen=True)
class BuiltMap:
    """What :func:`build_map` made: the bundle, its map size, ``W`` (and whether it was
    given), ``K`` and the centroid refits."""

    path: Path
    images: int
    w: float
    w_source: str
    k: int
    centroids: dict[str, CentroidFit] = field(default_factory=dict)

    def summary(self) -> list[str]:
        """One line per refit, then the map and fusion settings."""
        lines = []
        for role, fit in self.centroids.items():
            lines.append(
                f"{role}: NetVLAD centroids refitted on {len(fit.rows)} map images "
                f"({fit.reason}), K {fit.k_from} -> {fit.k_to}"
            )
        return [*lines, f"map: {self.images} images, K = {self.k}, W = {self.w} ({self.w_source})"]


class _Laps:
    """Seconds of each named step of a run, in order, for ``metrics.json``."""

    def __init__(self) -> None:
        self.start = self.last = time.monotonic()
        self.seconds: dict[str, float] = {}

    def __call__(self, step: str) -> None:
        now = time.monotonic()
        self.seconds[f"{step}_s"] = round(now - self.last, 3)
        self.last = now

    def all(self) -> dict[str, float]:
        return self.seconds | {"total_s": round(time.monotonic() - self.start, 3)}


@dataclass(frozen=True)
class _Checked:
    """A build's inputs, all checked: the map's rows, the models, the refits to run, and what
    identifies the images (and the segmenter, for SD) in the work stores' metadata."""

    table: GeoImageTable
    models: dict[str, ZooModel]
    plans: dict[str, CentroidFit]
    identity: dict[str, dict[str, str]]


def _check_inputs(
    table: GeoImageTable,
    models: dict[str, ZooModel],
    k: int,
    w: float | None,
    fit_centroids: bool,
) -> _Checked:
    """Refuse a map or ``K`` the reference population cannot use, a ``W`` outside [0, 1] and
    an image whose header is unreadable; plan the centroid refits (which refuses them when
    they cannot be run)."""
    n = len(table)
    if n < 2:
        raise SemlocInputError(f"{table.source}: a map needs at least 2 images, got {n}")
    if not 1 <= k <= n - 1:
        raise SemlocInputError(
            f"--k {k}: at most {n - 1} for a map of {n} images "
            "(a reference image's list leaves out the image itself)"
        )
    if w is not None and not 0.0 <= w <= 1.0:
        raise SemlocInputError(f"--w {w}: must be in [0, 1]")
    for path in table.paths():
        image_size(table.resolve(path))
    plans = plan_centroid_fits(models, n, fit_centroids)
    images = {"images_sha256": images_fingerprint(table)}
    segmenter = {"segmenter_sha256": models["segmentation"].weights_sha256}
    return _Checked(table, models, plans, {"ld": images, "sd": images | segmenter})


def _write_bundle(
    out: Path,
    checked: _Checked,
    stores: dict[str, DescriptorStore],
    fusion: dict[str, Any],
    name: str,
    source: dict[str, str],
    thumbnail_height: int,
    metrics: dict[str, Any],
    laps: _Laps,
    features: tuple[RerankOptions, Path] | None,
) -> None:
    """Write the localizer bundle (atomically): the prior map of the described stores (and
    ``features``: the options and work store of the map's local features), the
    self-excluded reference population, ``metrics.json`` and ``localizer.yaml``."""
    table, models, plans = checked.table, checked.models, checked.plans
    with writing_bundle(out) as tmp:
        vectors: dict[str, np.ndarray] = {m: stores[m].vectors for m in METHODS}
        map_section = write_prior_map(tmp, models, table, vectors, thumbnail_height)
        spec = localizer_spec(name, models, fusion, map_section, source)
        if features is not None:
            spec["rerank"] = write_map_features(tmp, table, *features)
        if plans:
            spec["centroids"] = {role: plan.record() for role, plan in plans.items()}
        indexes = bundle_localizer(tmp, spec, models, table).indexes
        save_reference(tmp, self_excluded_reference(indexes, stores, fusion["k"]))
        laps("bundle")
        write_json_atomic(tmp / METRICS_FILE, metrics | {"timings_s": laps.all()})
        write_yaml(tmp / LOCALIZER_FILE, spec)


def build_map(
    out: str | os.PathLike,
    *,
    ld: str | os.PathLike,
    sd: str | os.PathLike,
    segmenter: str | os.PathLike,
    images: str | os.PathLike | None = None,
    data: str | os.PathLike | None = None,
    format: str | None = None,
    w: float | None = None,
    k: int = 10,
    fit_centroids: bool = False,
    name: str | None = None,
    batch_size: int = BATCH_SIZE,
    thumbnail_height: int = 48,
    progress: bool = True,
    on_chunk: ChunkHook | None = None,
    rerank: RerankOptions | None = None,
) -> BuiltMap:
    """Build a localizer bundle at ``out`` from the geo-tagged images of the photo folder
    ``images`` or the database rows of ``data`` (see the module docstring), resumably.

    ``ld``, ``sd``, ``segmenter``: model cards or bundle folders. ``w``: Eq. 3.6 weight
    (default :data:`DEFAULT_W`); ``k``: fused list length (below the map size);
    ``fit_centroids``: refit both NetVLADs' centroids on the map. ``batch_size``: images
    described (and stored) per chunk; ``progress``: a progress bar on stderr; ``on_chunk``:
    called after each stored chunk; ``rerank``: also extract the map's local features
    (into the work folder, reused by a resumed build), so that the localizer re-ranks
    (:mod:`semloc.zoo.reranking`). Everything is checked before the first image is
    described; the work folder ``<out>.partial`` is removed once the bundle is in place.
    """
    laps = _Laps()
    out = Path(out)
    work = out.resolve().with_name(out.resolve().name + WORK_SUFFIX)
    check_bundle_target(out)
    guard_output(work, OUTPUT_MARKER, WORK_FOLDER, empty_ok=False)  # removed when done
    table = read_map_table(images, data, format)
    checked = _check_inputs(table, load_map_models(segmenter, ld, sd), k, w, fit_centroids)
    models = checked.models
    laps("check")
    with _stopping_resumably(work):
        claim_output_dir(work, WORK_FOLDER, empty_ok=False)
        paths = [table.resolve(p) for p in table.paths()]
        for role, plan in checked.plans.items():
            folder = work / "models" / role
            models[role] = refit_centroids(plan, models, paths, folder, checked.identity[role])
        laps("centroids")
        stores, described = describe_map(
            models, table, work, checked.identity, batch_size, progress, on_chunk
        )
        laps("describe")
        features = None
        if rerank is not None:
            store = work / "local-features"
            map_features(store, rerank, table.paths(), table_images(table))
            features = (rerank, store)
            laps("local_features")
        fusion = decision_fusion(
            DEFAULT_W if w is None else w,
            k,
            f"{min(len(table), REFERENCE_QUERIES)} map images, self excluded",
        )
        fusion["w_source"] = "default" if w is None else "given"
        metrics = {
            "queries": 0,
            "map_images": len(table),
            "counts": table.counts(),
            "reference_queries": fusion["reference_queries"],
            "described_this_run": described,
        }
        source = {"images": str(images)} if images is not None else {"data": str(data)}
        _write_bundle(
            out,
            checked,
            stores,
            fusion,
            name or out.name,
            source,
            thumbnail_height,
            metrics,
            laps,
            features,
        )
    shutil.rmtree(work, ignore_errors=True)
    return BuiltMap(out, len(table), fusion["w"], fusion["w_source"], k, checked.plans)
