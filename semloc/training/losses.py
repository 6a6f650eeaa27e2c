"""The weakly supervised triplet ranking loss of NetVLAD (thesis Eq. 3.4)."""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from semloc.errors import SemlocInputError

Reduction = Literal["mean", "sum"]


def triplet_ranking_loss(
    query: Tensor,
    positive: Tensor,
    negatives: Tensor,
    margin: float = 0.1,
    negative_mask: Tensor | None = None,
    reduction: Reduction = "mean",
) -> Tensor:
    """Eq. 3.4 over a batch of tuples ``(q, p, {n_j})``.

    For each tuple ``L = sum_j max(d^2(q, p) + m - d^2(q, n_j), 0)`` with ``d^2`` the
    squared Euclidean distance between descriptors: the loss is zero once every
    negative is farther from the query than the positive by the margin ``m``
    (0.1 in NetVLAD, for L2-normalised descriptors).

    Shapes: ``query``, ``positive`` ``(B, D)``; ``negatives`` ``(B, N, D)``.
    ``negative_mask`` ``(B, N)`` is True for real negatives and False for padding
    (a tuple with fewer than N negatives); padding contributes nothing. The
    per-tuple sums are averaged over the B tuples (``"mean"``, so the loss scale
    does not depend on the batch size) or added up (``"sum"``).
    """
    if query.shape != positive.shape or query.ndim != 2:
        raise SemlocInputError(
            f"query {tuple(query.shape)} and positive {tuple(positive.shape)} must both be (B, D)"
        )
    if negatives.ndim != 3 or (negatives.shape[0], negatives.shape[2]) != tuple(query.shape):
        raise SemlocInputError(
            f"negatives {tuple(negatives.shape)} must be (B, N, D) for query {tuple(query.shape)}"
        )
    if negative_mask is not None and negative_mask.shape != negatives.shape[:2]:
        raise SemlocInputError(
            f"negative_mask {tuple(negative_mask.shape)} must be (B, N) = {negatives.shape[:2]}"
        )
    if reduction not in ("mean", "sum"):
        raise SemlocInputError(f"reduction {reduction!r}: expected 'mean' or 'sum'")
    d2_positive = (query - positive).pow(2).sum(-1)  # (B,)
    d2_negatives = (query[:, None] - negatives).pow(2).sum(-1)  # (B, N)
    hinge = torch.relu(d2_positive[:, None] + margin - d2_negatives)
    if negative_mask is not None:
        hinge = torch.where(negative_mask, hinge, torch.zeros_like(hinge))
    per_tuple = hinge.sum(1)
    return per_tuple.mean() if reduction == "mean" else per_tuple.sum()


def semi_hard_mask(query: Tensor, positive: Tensor, negatives: Tensor) -> Tensor:
    """``(B, N)``: True for each negative farther from its query than the positive,
    ``d^2(q, n_j) > d^2(q, p)`` (no gradient). Training on these alone is FaceNet's
    semi-hard selection (Schroff et al., 2015): the negatives already closer than the
    positive are dropped, so that a network whose outputs are all the same, which makes
    every hinge of Eq. 3.4 equal to the margin, is not a lower loss than where it
    started."""
    with torch.no_grad():
        d2_positive = (query - positive).pow(2).sum(-1)
        d2_negatives = (query[:, None] - negatives).pow(2).sum(-1)
        return d2_negatives > d2_positive[:, None]
