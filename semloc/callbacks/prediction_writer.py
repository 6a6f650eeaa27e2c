"""DescriptorPredictionWriter: ``semloc predict`` writes descriptor stores, as ``semloc extract``.

Lightning's way of running a trained model over a dataset: the datamodule's
``predict_dataloader`` gives one ordered loader per traversal
(:attr:`~semloc.data.datamodule.GeoDataModule.predict_tables`), the task's
``predict_step`` returns ``{"descriptors", "index"}`` (the table rows described), and this
:class:`~lightning.pytorch.callbacks.BasePredictionWriter` streams each batch into a
:class:`~semloc.data.descriptor_store.DescriptorStoreWriter`, one store
``<out>/<traversal>.npy/.json`` per loader, with the sidecar ``semloc extract`` writes
(model id and hash of the checkpoint, modality, L2 normalisation, precision). Only the
batch being written is held in memory, and a store appears only once all its rows are
written; an interrupted or failed run leaves no store that looks complete.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter

from semloc.data.datamodule import attached_datamodule
from semloc.data.descriptor_store import DescriptorStoreWriter
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.models.inference import Precision
from semloc.tasks.extract import store_meta
from semloc.tasks.place_recognition import PlaceRecognitionModule

STORE_PRECISIONS: dict[str, Precision] = {"32-true": "fp32", "bf16-mixed": "bf16"}
"""``trainer.precision`` -> the ``precision`` a store records (that of ``semloc extract``)."""


class DescriptorPredictionWriter(BasePredictionWriter):
    """Write the predicted descriptors of each traversal into the store ``out/<traversal>``.

    Args:
        out: folder of the stores (created if missing).

    ``stores`` lists the ``.npy`` of every store written, in traversal order.
    """

    def __init__(self, out: str | os.PathLike) -> None:
        super().__init__(write_interval="batch")
        self.out = Path(out)
        self.stores: list[Path] = []
        self._meta: dict[str, Any] = {}
        self._dim = 0
        self._open = ExitStack()
        self._store: DescriptorStoreWriter | None = None

    def on_predict_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Refuse what no store can record, then fix the sidecar of this checkpoint."""
        if not isinstance(pl_module, PlaceRecognitionModule):
            raise SemlocInputError(
                f"model: predict writes the stores of a PlaceRecognitionModule, "
                f"got {type(pl_module).__name__}"
            )
        if trainer.ckpt_path is None:
            raise SemlocInputError("ckpt_path: expected the checkpoint to describe with, got none")
        if trainer.world_size > 1:
            raise SemlocInputError("trainer.devices: predict writes its stores from one device")
        precision = STORE_PRECISIONS.get(str(trainer.precision))
        if precision is None:
            raise SemlocInputError(
                f"trainer.precision: expected one of {', '.join(STORE_PRECISIONS)}, "
                f"got {trainer.precision}"
            )
        pl_module.net.check_initialised(pl_module.hparams.allow_uninitialised)
        checkpoint, datamodule = Path(trainer.ckpt_path), attached_datamodule(trainer)
        self.stores, self._dim = [], pl_module.net.descriptor_dim
        self._meta = store_meta(checkpoint, pl_module, datamodule, precision)

    def write_on_batch_end(
        self,
        trainer: L.Trainer,
        pl_module: L.LightningModule,
        prediction: Any,
        batch_indices: Sequence[int] | None,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int,
    ) -> None:
        """Append one batch to the store of loader ``dataloader_idx``'s traversal."""
        if batch_idx == 0:
            self._finish()
            self._start(attached_datamodule(trainer).predict_tables[dataloader_idx])
        assert self._store is not None, "_start opened the store of this loader"
        rows = prediction["index"].cpu().numpy()
        expected = np.arange(self._store.rows_done, self._store.rows_done + len(rows))
        if not np.array_equal(rows, expected):
            raise SemlocInputError(
                f"{self._store.npy_path}: rows {rows[:3].tolist()}... predicted where rows "
                f"{expected[:3].tolist()}... were due: the predict loader must keep table order"
            )
        self._store.write(prediction["descriptors"].float().cpu().numpy())

    def on_predict_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._finish()

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException
    ) -> None:
        """Drop the store being written: no partial store is left behind."""
        self._store = None
        self._open.__exit__(type(exception), exception, exception.__traceback__)

    def _start(self, table: GeoImageTable) -> None:
        """Open the store of ``table``'s traversal, its rows in table order."""
        name = table.traversals[0]
        meta = {**self._meta, "traversal": name, "paths": table.paths()}
        writer = DescriptorStoreWriter(self.out / name, len(table), self._dim, meta)
        self._store = self._open.enter_context(writer)

    def _finish(self) -> None:
        """Complete the open store; refused in one line when rows are missing (a limit on
        the predict batches), and then removed."""
        if self._store is None:
            return
        store, self._store = self._store, None
        self._open.close()
        self.stores.append(store.npy_path)
