"""Descriptor extraction: a trained PlaceRecognitionModule over a dataset, one store per traversal.

The images are built exactly as in training: modality (RGB or colour-coded
segmentation), image size and mask folder come from the datamodule
hyper-parameters that Lightning saves in the checkpoint
(``datamodule_hyper_parameters``), and the images go through the same
:class:`~semloc.data.datamodule.GeoDataModule` dataset code. Rows are embedded
batch by batch and streamed into a resumable
:class:`~semloc.data.descriptor_store.DescriptorStoreWriter`, so RAM stays bounded and
an interrupted run continues where it stopped; a store that is already complete
for the same checkpoint and rows is kept as it is.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from torch import Tensor
from torch.utils.data import DataLoader, Subset

from semloc.data.datamodule import GeoDataModule
from semloc.data.descriptor_store import DescriptorStoreWriter, is_complete_store, store_files
from semloc.data.loading import AUTO, Workers, loader_options
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.descriptors.shards import SHARD_KEY, Shard
from semloc.errors import require_file
from semloc.models.checkpoint import read_checkpoint
from semloc.models.inference import Precision, inference_mode, inference_runner
from semloc.retrieval.scoring import TableDescriber
from semloc.tasks.place_recognition import PlaceRecognitionModule

DATAMODULE_KEY = "datamodule_hyper_parameters"
# datamodule settings that do not shape the images or the split, or that extraction sets itself
_IGNORED_DATAMODULE_KEYS = {"root", "generate", "generate_seed", "query_traversals"}


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def datamodule_settings(checkpoint: Path, image_size: tuple[int, int] | None) -> dict[str, Any]:
    """The checkpoint's GeoDataModule arguments that decide the images and the split.

    A checkpoint saved without a datamodule gets GeoDataModule's defaults (RGB, its
    image size), with a warning. Every traversal stays available (``query_traversals``
    is dropped): extra queries can only widen the split's guard gap, never move a
    row into another split.
    """
    saved = read_checkpoint(checkpoint, mmap=True)
    hparams = saved.get(DATAMODULE_KEY)
    if hparams is None:
        Console(stderr=True).print(
            f"[yellow]{checkpoint}: no {DATAMODULE_KEY}; using GeoDataModule defaults "
            "(rgb images)[/yellow]"
        )
        hparams = {}
    accepted = set(inspect.signature(GeoDataModule).parameters) - _IGNORED_DATAMODULE_KEYS
    settings = {k: v for k, v in dict(hparams).items() if k in accepted}
    if image_size is not None:
        settings["image_size"] = tuple(image_size)
    return settings


def _load_module(checkpoint: Path) -> PlaceRecognitionModule:
    """The trained module on CPU, refusing random NetVLAD centroids unless trained with them."""
    module = PlaceRecognitionModule.load_from_checkpoint(checkpoint, map_location="cpu")
    module.net.check_initialised(module.hparams.allow_uninitialised)
    return module


def _model_id(checkpoint: Path, module: PlaceRecognitionModule, datamodule: GeoDataModule) -> str:
    """Checkpoint stem + what shapes the descriptor: backbone, K, modality, input size."""
    hp, dm = module.hparams, datamodule.hparams
    height, width = dm.image_size
    projection = f",pca{module.net.descriptor_dim}" if module.net.projection is not None else ""
    return (
        f"{checkpoint.stem}[{hp.backbone},netvlad{hp.num_clusters}{projection},"
        f"{dm.modality},{height}x{width}]"
    )


def store_meta(
    checkpoint: Path,
    module: PlaceRecognitionModule,
    datamodule: GeoDataModule,
    precision: Precision,
) -> dict[str, Any]:
    """The sidecar fields a store of ``module``'s descriptors shares across traversals:
    what made it (model id, checkpoint hash), its input modality, normalisation and
    precision. `semloc extract` and `semloc predict` both write these."""
    return {
        "model_id": _model_id(checkpoint, module, datamodule),
        "model_hash": _sha256(checkpoint),
        "modality": datamodule.hparams.modality,
        "normalisation": "l2",
        "precision": precision,
    }


def _select_rows(
    datamodule: GeoDataModule,
    traversal: str | None,
    split: str | None,
    role: str | None,
) -> list[GeoImageTable]:
    """One table per selected traversal, rows in table order.

    The geographic split is assigned (as in training) only when ``split`` is asked
    for, so that extraction without a split works on any dataset.
    """
    if split is None:
        table = read_dataset(datamodule.root, format=datamodule.hparams.format)
    else:
        table = datamodule.load_table()
    table = table.select(role=role, split=split)
    names = [traversal] if traversal is not None else table.traversals
    return [table.select(traversal=name) for name in names]


def _embed_into(
    run: Callable[[Tensor], Tensor],
    loader: DataLoader,
    writer: DescriptorStoreWriter,
    progress: Progress,
    task: TaskID,
) -> None:
    """Embed every batch of ``loader`` and append the descriptors to ``writer``."""
    for batch in loader:
        descriptors = run(batch["image"]).numpy()
        writer.write(descriptors)
        progress.advance(task, len(descriptors))


def _extract_one(
    run: Callable[[Tensor], Tensor],
    dim: int,
    datamodule: GeoDataModule,
    table: GeoImageTable,
    out: Path,
    meta: dict[str, Any],
    progress: Progress,
    shard: Shard | None = None,
) -> Path:
    """Write (or resume, or keep when already complete) the store of one traversal, or of
    its ``shard`` (:mod:`semloc.descriptors.shards`)."""
    name = table.traversals[0]
    meta = {**meta, "traversal": name}
    if shard is not None:
        rows = shard.rows(len(table))
        meta[SHARD_KEY] = shard.record(len(table))
        name = shard.store_name(name)
        if not rows:  # more shards than rows: an empty store, so that the merge finds it
            meta["paths"] = []
            with DescriptorStoreWriter(out / name, 0, dim, meta):
                return store_files(out / name)[0]
        table = table.subset(list(rows))
    npy_path, _ = store_files(out / name)
    meta["paths"] = table.paths()
    if is_complete_store(npy_path, dim, meta):
        return npy_path
    dataset = datamodule.dataset(table)
    with DescriptorStoreWriter(out / name, len(table), dim, meta, resume=True) as writer:
        task = progress.add_task(name, total=len(table), completed=writer.rows_done)
        remaining = Subset(dataset, range(writer.rows_done, len(table)))
        loader = DataLoader(
            remaining,
            batch_size=datamodule.hparams.eval_batch_size,
            shuffle=False,
            **loader_options(datamodule.hparams.num_workers),
        )
        _embed_into(run, loader, writer, progress, task)
    return npy_path


def extract_store(
    checkpoint: str | Path,
    data: str | Path,
    out: str | Path,
    traversal: str | None = None,
    split: str | None = None,
    role: str | None = None,
    batch_size: int = 32,
    image_size: tuple[int, int] | None = None,
    progress: bool = True,
    precision: Precision = "fp32",
    optimised: bool = True,
    num_workers: Workers = AUTO,
    shard: Shard | None = None,
) -> list[Path]:
    """Embed the selected images of ``data`` with ``checkpoint``; one store per traversal.

    Args:
        checkpoint: a Lightning checkpoint of a :class:`PlaceRecognitionModule`.
        data: a dataset folder (or manifest) readable by :func:`read_dataset`.
        out: folder of the stores ``<out>/<traversal>.npy`` + ``.json``.
        traversal, split, role: keep only these rows (all when None); ``split`` uses
            the checkpoint's geographic split settings.
        batch_size: images per forward pass.
        image_size: network input (height, width); the training size when None.
        progress: show a progress bar on stderr.
        precision: ``fp32`` (the training numbers) or ``bf16`` autocast (faster on a CPU
            with native bf16, refused on one without; it moves descriptors, so the store
            records it and a store of the other precision is recomputed).
        optimised: run the inference path chosen for this machine
            (:func:`~semloc.models.inference.inference_runner`: the same fp32
            descriptors up to float rounding, never slower than the plain network);
            ``False`` runs the plain network itself, to measure the difference.
        num_workers: DataLoader workers decoding images, or ``auto`` for this machine
            (:mod:`semloc.data.loading`), whatever the training run used.
        shard: describe only this contiguous slice of each traversal, into
            ``<traversal>.shard-<i>-of-<N>`` (merged by
            :func:`~semloc.descriptors.shards.merge_shards`).

    Returns the ``.npy`` paths, in traversal order. Runs on CUDA when available.
    """
    checkpoint, out = Path(checkpoint), Path(out)
    require_file(checkpoint, "checkpoint")
    settings = datamodule_settings(checkpoint, image_size)
    loading = {"eval_batch_size": batch_size, "num_workers": num_workers}
    datamodule = GeoDataModule(root=str(data), **{**settings, **loading})
    tables = _select_rows(datamodule, traversal, split, role)
    module = _load_module(checkpoint)
    module.to(torch.device("cuda" if torch.cuda.is_available() else "cpu"))
    meta = store_meta(checkpoint, module, datamodule, precision)
    columns = (
        TextColumn("{task.description:>20}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    dim = module.net.descriptor_dim
    with (
        inference_mode(module.net, precision, optimised) as run,
        Progress(*columns, console=Console(stderr=True), disable=not progress) as bar,
    ):
        return [_extract_one(run, dim, datamodule, t, out, meta, bar, shard) for t in tables]


def checkpoint_describer(checkpoint: str | Path, precision: Precision = "fp32") -> TableDescriber:
    """A :data:`~semloc.retrieval.scoring.TableDescriber` of a trained
    PlaceRecognitionModule checkpoint, for ``semloc evaluate``: each table's images are
    built as in training (the checkpoint's modality and image size, through
    :class:`GeoDataModule`; an SD checkpoint reads the rows' ``label_path`` masks) and
    described by the inference copy of the network."""
    checkpoint = Path(checkpoint)
    require_file(checkpoint, "checkpoint")
    run = inference_runner(_load_module(checkpoint).net, precision)
    # only its image building is used: the rows (and their folder) come with each table
    datamodule = GeoDataModule(root="", **datamodule_settings(checkpoint, None))

    def describe(table: GeoImageTable) -> np.ndarray:
        return np.concatenate([run(batch["image"]).numpy() for batch in datamodule.loader(table)])

    return describe
