import math

import pytest
import torch

from semloc.errors import SemlocInputError
from semloc.training.losses import (
    multi_similarity_loss,
    multi_similarity_pairs,
    semi_hard_mask,
    triplet_ranking_loss,
)

# Two tuples in 2-D, margin m = 0.1, squared Euclidean distances (Eq. 3.4):
# tuple 0: q=(0,0) p=(0.1,0): d2(q,p)=0.01
#   n=(0.2,0): 0.01+0.1-0.04 = 0.07;  n=(0.3,0): 0.01+0.1-0.09 = 0.02;
#   n=(1,0):   0.01+0.1-1.00 < 0 -> 0;                         L0 = 0.09
# tuple 1: q=(0,0) p=(0,0.3): d2(q,p)=0.09
#   n=(0,0.2): 0.09+0.1-0.04 = 0.15;  n=(0.5,0): 0.09+0.1-0.25 < 0 -> 0;
#   n=(0,0.1): 0.09+0.1-0.01 = 0.18 -> L1 = 0.33, or 0.15 when it is padding
QUERY = torch.zeros(2, 2)
POSITIVE = torch.tensor([[0.1, 0.0], [0.0, 0.3]])
NEGATIVES = torch.tensor(
    [[[0.2, 0.0], [0.3, 0.0], [1.0, 0.0]], [[0.0, 0.2], [0.5, 0.0], [0.0, 0.1]]]
)


def test_matches_the_hand_computation():
    loss = triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES, margin=0.1)
    assert float(loss) == pytest.approx((0.09 + 0.33) / 2)
    total = triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES, margin=0.1, reduction="sum")
    assert float(total) == pytest.approx(0.42)


def test_masked_negatives_contribute_nothing():
    mask = torch.tensor([[True, True, True], [True, True, False]])
    negatives = NEGATIVES.clone()
    negatives[1, 2] = 1e6  # padding content is irrelevant
    loss = triplet_ranking_loss(QUERY, POSITIVE, negatives, 0.1, negative_mask=mask)
    assert float(loss) == pytest.approx((0.09 + 0.15) / 2)
    all_padding = torch.zeros_like(mask)
    assert float(triplet_ranking_loss(QUERY, POSITIVE, negatives, negative_mask=all_padding)) == 0


def test_zero_loss_and_zero_gradient_once_the_margin_holds():
    query = torch.zeros(1, 3, requires_grad=True)
    positive = torch.tensor([[0.1, 0.0, 0.0]])
    negatives = torch.tensor([[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]])  # d2 = 1 > 0.01 + 0.1
    loss = triplet_ranking_loss(query, positive, negatives)
    loss.backward()
    assert loss.item() == 0.0
    assert torch.count_nonzero(query.grad) == 0


def test_gradient_pulls_the_positive_and_pushes_the_negatives():
    query = QUERY.clone().requires_grad_()
    triplet_ranking_loss(query, POSITIVE, NEGATIVES).backward()
    # tuple 0 has two violating negatives, so dL0/dq = 2*2(q-p) - 2(q-n1) - 2(q-n2);
    # at q = 0, x-component: (-0.4 + 0.4 + 0.6) = 0.6, halved by the mean over 2 tuples
    torch.testing.assert_close(query.grad[0], torch.tensor([0.3, 0.0]))


def test_semi_hard_keeps_the_negatives_farther_than_the_positive():
    # tuple 0: d2(q,p) = 0.01, negatives 0.04, 0.09, 1.0: all farther;
    # tuple 1: d2(q,p) = 0.09, negatives 0.04 (closer), 0.25, 0.01 (closer)
    mask = semi_hard_mask(QUERY, POSITIVE, NEGATIVES)
    assert mask.tolist() == [[True, True, True], [False, True, False]]
    # Eq. 3.4 on those: tuple 0 keeps 0.09, tuple 1 has no violating one left
    assert float(triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES, 0.1, mask)) == pytest.approx(
        0.09 / 2
    )
    # a constant output (every distance 0) keeps no negative, so it is no lower a loss
    same = torch.ones(2, 2)
    assert not semi_hard_mask(same, same, same[:, None].expand(2, 3, 2)).any()


def test_shape_and_reduction_errors():
    with pytest.raises(SemlocInputError, match="must both be"):
        triplet_ranking_loss(QUERY, POSITIVE[:1], NEGATIVES)
    with pytest.raises(SemlocInputError, match=r"must be \(B, N, D\)"):
        triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES[:, :, :1])
    with pytest.raises(SemlocInputError, match="negative_mask"):
        triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES, negative_mask=torch.ones(2, 2).bool())
    with pytest.raises(SemlocInputError, match="reduction"):
        triplet_ranking_loss(QUERY, POSITIVE, NEGATIVES, reduction="max")


# Multi-similarity on four unit vectors, places [0, 0, 1, 1]: S01 = 0.8, S02 = 0.6,
# S03 = 0, S12 = 0.96, S13 = 0.6, S23 = 0.8. With epsilon 0.1:
# anchor 0: positive 1 (0.8 - 0.1 < hardest negative 0.6? no), negatives (+0.1 > 0.8? no)
#   -> nothing kept, L0 = 0; anchor 3 likewise.
# anchor 1: positive 0 kept (0.7 < 0.96), negative 2 kept (1.06 > 0.8), 3 not (0.7)
#   -> L1 = log(1 + e^-0.8) / 1 + log(1 + e^(50 * 0.96)) / 50; anchor 2 likewise.
MS_DESCRIPTORS = torch.tensor([[1.0, 0.0], [0.8, 0.6], [0.6, 0.8], [0.0, 1.0]])
MS_LABELS = torch.tensor([0, 0, 1, 1])


def test_multi_similarity_miner_keeps_the_informative_pairs():
    positive, negative = multi_similarity_pairs(MS_DESCRIPTORS @ MS_DESCRIPTORS.T, MS_LABELS)
    assert positive.nonzero().tolist() == [[1, 0], [2, 3]]
    assert negative.nonzero().tolist() == [[1, 2], [2, 1]]


def test_multi_similarity_loss_matches_the_hand_computation():
    per_anchor = math.log1p(math.exp(-0.8)) + math.log1p(math.exp(48.0)) / 50
    loss = multi_similarity_loss(MS_DESCRIPTORS, MS_LABELS, alpha=1, beta=50, base=0, epsilon=0.1)
    assert float(loss) == pytest.approx(2 * per_anchor / 4, rel=1e-6)
    # base 0.5 shifts every similarity: log(1 + e^-(0.8 - 0.5)) + log(1 + e^(50 (0.96 - 0.5))) / 50
    shifted = math.log1p(math.exp(-0.3)) + math.log1p(math.exp(50 * 0.46)) / 50
    loss = multi_similarity_loss(MS_DESCRIPTORS, MS_LABELS, base=0.5)
    assert float(loss) == pytest.approx(shifted / 2, rel=1e-5)


def test_multi_similarity_gradient_pulls_places_together_and_apart():
    x = MS_DESCRIPTORS.clone().requires_grad_(True)
    multi_similarity_loss(x, MS_LABELS).backward()
    step = torch.nn.functional.normalize(x.detach() - 0.01 * x.grad, dim=1)
    similarity = step @ step.T
    assert similarity[1, 0] > 0.8 and similarity[1, 2] < 0.96  # positive closer, negative away
    with pytest.raises(SemlocInputError, match=r"must be \(N, D\) with labels \(N,\)"):
        multi_similarity_loss(MS_DESCRIPTORS, MS_LABELS[:3])
