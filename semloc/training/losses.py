"""The losses of place-recognition training: the weakly supervised triplet ranking loss of
NetVLAD (thesis Eq. 3.4, on tuples with cached hard negatives) and the multi-similarity
loss with online in-batch mining (Wang et al., CVPR 2019; on batches of place classes,
the GSV-Cities recipe of MixVPR and BoQ)."""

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


def multi_similarity_pairs(
    similarity: Tensor, labels: Tensor, epsilon: float = 0.1
) -> tuple[Tensor, Tensor]:
    """The multi-similarity miner: ``(N, N)`` masks of the positive and negative pairs
    kept for each anchor (row), no gradient.

    With ``S`` the similarities, a positive pair ``(i, j)`` (same label, ``j != i``) is kept
    when ``S_ij - epsilon < max_k S_ik`` over the anchor's negatives (it is not already
    clearly closer than every negative), a negative pair ``(i, k)`` when
    ``S_ik + epsilon > min_j S_ij`` over its positives (it comes within ``epsilon`` of the
    hardest positive). An anchor without positives or without negatives keeps none.
    """
    with torch.no_grad():
        same = labels[:, None] == labels[None, :]
        eye = torch.eye(len(labels), dtype=torch.bool, device=labels.device)
        positive, negative = same & ~eye, ~same
        inf = torch.tensor(float("inf"), dtype=similarity.dtype, device=similarity.device)
        hardest_negative = torch.where(negative, similarity, -inf).amax(1, keepdim=True)
        hardest_positive = torch.where(positive, similarity, inf).amin(1, keepdim=True)
        keep_positive = positive & (similarity - epsilon < hardest_negative)
        keep_negative = negative & (similarity + epsilon > hardest_positive)
    return keep_positive, keep_negative


def _log_one_plus_sum_exp(values: Tensor, mask: Tensor) -> Tensor:
    """Per row, ``log(1 + sum_j exp(values_ij))`` over the masked entries (0 for none),
    computed stably."""
    masked = torch.where(mask, values, torch.full_like(values, float("-inf")))
    return torch.logsumexp(torch.cat([masked, torch.zeros_like(values[:, :1])], dim=1), dim=1)


def multi_similarity_loss(
    descriptors: Tensor,
    labels: Tensor,
    alpha: float = 1.0,
    beta: float = 50.0,
    base: float = 0.0,
    epsilon: float = 0.1,
) -> Tensor:
    """The multi-similarity loss of ``(N, D)`` L2-normalised descriptors with place
    ``labels`` ``(N,)``, its pairs mined in the batch (:func:`multi_similarity_pairs`).

    With cosine similarities ``S = X X^T`` and each anchor's kept positives ``P_i`` and
    negatives ``N_i``::

        L_i = 1/alpha log(1 + sum_{P_i} exp(-alpha (S_ij - base)))
            + 1/beta  log(1 + sum_{N_i} exp( beta (S_ik - base)))

    averaged over the ``N`` anchors (anchors with no kept pair add 0). The defaults are
    those MixVPR and BoQ train with (alpha 1, beta 50, base 0, miner epsilon 0.1).
    """
    if descriptors.ndim != 2 or labels.shape != descriptors.shape[:1]:
        raise SemlocInputError(
            f"descriptors {tuple(descriptors.shape)} must be (N, D) with labels (N,), "
            f"got labels {tuple(labels.shape)}"
        )
    similarity = descriptors @ descriptors.T
    keep_positive, keep_negative = multi_similarity_pairs(similarity, labels, epsilon)
    pulled = _log_one_plus_sum_exp(-alpha * (similarity - base), keep_positive) / alpha
    pushed = _log_one_plus_sum_exp(beta * (similarity - base), keep_negative) / beta
    return (pulled + pushed).mean()
