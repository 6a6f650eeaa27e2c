"""WeightedFusionNet: feature-level fusion that starts where decision-level fusion is.

The thesis's Hybrid-VL_FL network (Fig. 3.16, :mod:`semloc.models.fusion`) maps [SD ‖ LD]
through randomly initialised convolutions and fully connected layers; the thesis found it
below its decision-level fusion (Section 4.5), and so does semloc on every benchmark it
has (docs/pipeline.md). It has to learn from a few thousand tuples what the two inputs
already give for free.

This network keeps the inputs' geometry and learns only how much each dimension
counts: ``normalize(exp(s) * x)`` with one log-scale ``s`` per input dimension, zero at
the start. Both parts being L2-normalised, two outputs at the start are as far apart as

    ||f(x) - f(y)||^2 = (d_SD^2 + d_LD^2) / 2,

the equal-weight fusion of squared distances (the ``linear`` hybrid rule), but over the
whole database instead of two top-k lists. The triplet loss (Eq. 3.4) then fits a
diagonal metric: the weight of each part, and of each dimension in it. Weight decay
pulls ``s`` back towards zero, i.e. towards that equal-weight start.

Train it with ``optimizer: adamw`` (:class:`~semloc.tasks.fusion.FusionModule`): the
gradient of one dimension of an L2-normalised vector shrinks with its length and varies
with the descriptors, and AdamW's step does not.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.errors import SemlocInputError


class WeightedFusionNet(nn.Module):
    """[SD ‖ LD] descriptors ``(B, in_dim)`` → ``normalize(exp(s) * x)``, ``(B, in_dim)``.

    Args:
        in_dim: length of the concatenated input; the output has the same length.
    """

    def __init__(self, in_dim: int) -> None:
        super().__init__()
        self.in_dim = self.out_dim = int(in_dim)
        self.log_scale = nn.Parameter(torch.zeros(self.in_dim))  # s: log of each weight

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim != 2 or x.shape[1] != self.in_dim:
            raise SemlocInputError(
                f"WeightedFusionNet: expected (B, {self.in_dim}) descriptors, got {tuple(x.shape)}"
            )
        return F.normalize(x * self.log_scale.exp(), dim=1)
