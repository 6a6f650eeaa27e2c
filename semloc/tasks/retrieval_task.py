"""What every semloc task shares: validation and test steps that return ``embed(batch)``.

Each validation/test loader of the datamodule has a role
(``GeoDataModule.loader_roles``). For ``database`` and ``queries`` loaders the steps
return the batch's descriptors, which the
:class:`~semloc.callbacks.RetrievalValidation` callback collects to compute recall,
so any task that can embed a batch is selected by downstream localization
recall@5. Other roles go to :meth:`RetrievalTask.evaluate_batch`, which a task that
scores them itself (segmentation: mIoU on ``labelled`` images) overrides. The predict
step returns the descriptors with the table rows they describe, which
:class:`~semloc.callbacks.prediction_writer.DescriptorPredictionWriter` writes into
descriptor stores (``semloc predict``).
"""

from __future__ import annotations

import lightning as L
import torch
from lightning.fabric.utilities.data import AttributeDict

from semloc.data.datamodule import RETRIEVAL_ROLES, attached_datamodule
from semloc.errors import FINITE_NON_NEGATIVE, FINITE_POSITIVE, Check, integer, number

OPTIMISER_RANGES: dict[str, Check] = {
    "lr": FINITE_POSITIVE,
    "weight_decay": FINITE_NON_NEGATIVE,
    "momentum": number(0, 0.999),
}
"""The optimiser hyper-parameters every task has, with the values that can train."""

TRIPLET_RANGES: dict[str, Check] = {
    "margin": FINITE_POSITIVE,
    "tns_m": FINITE_POSITIVE,
    "positive_radius_m": FINITE_POSITIVE,
    "n_negatives": integer(1),
}
"""The triplet ranking loss's hyper-parameters (the NetVLAD and fusion tasks)."""

MULTI_SIMILARITY_RANGES: dict[str, Check] = {
    "ms_alpha": FINITE_POSITIVE,
    "ms_beta": FINITE_POSITIVE,
    "ms_base": number(-1, 1),
    "ms_epsilon": FINITE_NON_NEGATIVE,
}
"""The multi-similarity loss's and miner's hyper-parameters (similarities lie in [-1, 1])."""


class RetrievalTask(L.LightningModule):
    """Base class: subclasses implement :meth:`embed`."""

    hparams: AttributeDict  # for mypy: save_hyperparameters() fills an AttributeDict

    def embed(self, batch: dict) -> torch.Tensor:
        """(N, D) descriptors of a batch of images (or descriptors)."""
        raise NotImplementedError

    def evaluate_batch(self, batch: dict, batch_idx: int, role: str, split: str) -> None:
        """Score a batch of a non-retrieval loader (``role``) of ``split``; nothing here."""

    def loader_role(self, split: str, dataloader_idx: int) -> str:
        """The role of validation/test loader ``dataloader_idx`` of ``split``."""
        return attached_datamodule(self.trainer).loader_roles(split)[dataloader_idx]

    def _step(
        self, batch: dict, batch_idx: int, split: str, dataloader_idx: int
    ) -> torch.Tensor | None:
        role = self.loader_role(split, dataloader_idx)
        if role in RETRIEVAL_ROLES:
            return self.embed(batch)
        self.evaluate_batch(batch, batch_idx, role, split)
        return None

    def validation_step(
        self, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> torch.Tensor | None:
        return self._step(batch, batch_idx, "val", dataloader_idx)

    def test_step(
        self, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> torch.Tensor | None:
        return self._step(batch, batch_idx, "test", dataloader_idx)

    def predict_step(
        self, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> dict[str, torch.Tensor]:
        """``{"descriptors": (N, D) float32, "index": (N,) rows of the loader's table}``:
        the rows travel with their descriptors, so a writer can check it stores them in
        table order."""
        return {"descriptors": self.embed(batch).float(), "index": batch["index"]}
