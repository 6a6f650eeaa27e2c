"""What every semloc task shares: validation and test steps that return ``embed(batch)``.

The datamodule's validation/test loaders are ``[database, queries]``; the
:class:`~semloc.callbacks.RetrievalValidation` callback collects the returned
descriptors and computes recall, so any task that can embed a batch is selected by
downstream localization recall@5.
"""

from __future__ import annotations

import lightning as L
import torch


class RetrievalTask(L.LightningModule):
    """Base class: subclasses implement :meth:`embed`."""

    def embed(self, batch: dict) -> torch.Tensor:
        """(N, D) descriptors of a batch of images (or descriptors)."""
        raise NotImplementedError

    def validation_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> torch.Tensor:
        return self.embed(batch)

    def test_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> torch.Tensor:
        return self.embed(batch)
