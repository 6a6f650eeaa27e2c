"""GeM: generalised-mean pooling of a feature map (Radenović et al., 2018).

Per channel ``c`` of a local-feature map ``x`` (``N = h x w`` positions)::

    f_c = ( (1/N) sum_i max(x_ci, eps)^p )^(1/p)

``p = 1`` is average pooling and ``p -> inf`` max pooling; ``p`` is learnt (3 at start, as
in the paper). The ``C``-d vector is then, when ``output_dim`` is given, projected by a
linear layer (the "GeM + FC" of GSV-Cities) and L2-normalised. The clamp at ``eps``
makes the power defined: GeM pools non-negative activations, so a backbone cut before
its ReLU (semloc's AlexNet and VGG16, the mobile networks' linear bottleneck) loses its
negative responses here, as it would behind the ReLU the cut left out.
"""

from __future__ import annotations

from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class GeM(nn.Module):
    """GeM pooling: ``(B, dim, h, w)`` -> L2-normalised ``(B, output_dim)``.

    Args:
        dim: input channels (the backbone's ``out_channels``).
        p: initial exponent (learnt).
        output_dim: project the pooled ``dim``-d vector to this size (None: no projection,
            the descriptor is ``dim``-d).
        eps: the clamp that keeps the power defined.
    """

    name: ClassVar[str] = "gem"

    def __init__(
        self, dim: int, p: float = 3.0, output_dim: int | None = None, eps: float = 1e-6
    ) -> None:
        super().__init__()
        self.dim, self.eps = dim, eps
        self.p = nn.Parameter(nn.init.constant_(torch.empty(1), p))
        self.projection = nn.Linear(dim, output_dim) if output_dim is not None else None

    @property
    def arguments(self) -> dict[str, int | None]:
        """What rebuilds this layer (besides ``dim``; ``p`` is a weight): a bundle's record."""
        return {"output_dim": self.projection.out_features if self.projection is not None else None}

    @property
    def output_dim(self) -> int:
        return self.projection.out_features if self.projection is not None else self.dim

    def forward(self, x: Tensor) -> Tensor:
        pooled = x.clamp(min=self.eps).pow(self.p).mean(dim=(2, 3)).pow(1.0 / self.p)
        if self.projection is not None:
            pooled = self.projection(pooled)
        return F.normalize(pooled, dim=1)
