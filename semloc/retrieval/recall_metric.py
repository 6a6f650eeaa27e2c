"""Recall@N (thesis Section 4.1) as a torchmetrics ``Metric``: accumulated over batches and
summed across processes, for training loops that score retrieval batch by batch. The
whole-array metrics are in :mod:`semloc.retrieval.metrics`."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from semloc.errors import SemlocInputError
from semloc.retrieval.metrics import check_ns, sorted_ns


class RecallAtN(Metric):
    """Recall@N (thesis Section 4.1) accumulated over batches; DDP-safe (summed states).

    ``update(ranked, is_positive, has_positive=None)`` takes, for a batch of b queries,
    the ``(b, k)`` retrieved database indices (negative = no result, never a hit), the
    ``(b, k)`` bool mask ``is_positive[i, j]`` (the j-th retrieved image is a positive of
    query i, e.g. from :func:`is_positive_matrix`) and optionally ``(b,)``
    ``has_positive`` (query i has any positive in the database). Queries without a
    positive count as failures, exactly as :func:`recall_at_n`.

    ``compute()`` returns ``{"recall@N": tensor}`` for each N, plus
    ``"n_without_positive"`` when ``has_positive`` was given for every query.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False
    hits: Tensor  # states (add_state)
    total: Tensor
    flagged: Tensor
    without_positive: Tensor

    def __init__(self, ns: Sequence[int] = (1, 5, 10), **kwargs) -> None:
        super().__init__(**kwargs)
        self.ns = sorted_ns(ns)
        self.add_state(
            "hits", default=torch.zeros(len(self.ns), dtype=torch.long), dist_reduce_fx="sum"
        )
        self.add_state("total", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("flagged", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state(
            "without_positive", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum"
        )

    def update(
        self, ranked: Tensor, is_positive: Tensor, has_positive: Tensor | None = None
    ) -> None:
        """Add a batch; see the class docstring for the arguments."""
        if ranked.ndim != 2 or is_positive.shape != ranked.shape:
            raise SemlocInputError(
                f"RecallAtN: ranked {tuple(ranked.shape)} and is_positive "
                f"{tuple(is_positive.shape)} must both be (batch, k)"
            )
        check_ns(self.ns, ranked.shape[1])
        hits = is_positive.bool() & (ranked >= 0)
        if has_positive is not None:
            has_positive = has_positive.bool().reshape(-1)
            if has_positive.shape[0] != ranked.shape[0] or (hits.any(dim=1) & ~has_positive).any():
                raise SemlocInputError(
                    "RecallAtN: has_positive must be (batch,) and True wherever a hit is"
                )
            self.flagged += has_positive.numel()
            self.without_positive += (~has_positive).sum()
        for i, n in enumerate(self.ns):
            self.hits[i] += hits[:, :n].any(dim=1).sum()
        self.total += ranked.shape[0]

    def compute(self) -> dict[str, Tensor]:
        """Recall@N over all queries seen (0 before any update)."""
        total = self.total.clamp(min=1).float()
        out = {f"recall@{n}": self.hits[i].float() / total for i, n in enumerate(self.ns)}
        if self.total > 0 and self.flagged == self.total:
            out["n_without_positive"] = self.without_positive.clone()
        return out
