"""MixVPR: feature mixing of the whole map, then channel and row projections
(Ali-bey et al., WACV 2023).

The ``(C, h, w)`` feature map is read as ``C`` rows of ``N = h x w`` values (one flattened
spatial map per channel). ``mix_depth`` feature mixers each add to every row an MLP of
it (layer norm over the ``N`` values, ``N -> mlp_ratio N``, ReLU, ``-> N``), so that every
output value sees the whole map. Then a linear map over the channels (``C -> out_channels``)
and one over the positions (``N -> out_rows``, no bias) give an ``out_channels x
out_rows`` matrix, flattened channel by channel (index ``c * out_rows + r``) and
L2-normalised: 4096-d with the paper's 1024 channels x 4 rows.

The mixers are sized for a fixed map of ``grid = (h, w)`` positions (20 x 20 for
ResNet-50 cut after layer3 at 320 x 320, the published models). A map of another size
(another input resolution) is first average-pooled to ``grid`` (adaptively), so the
network runs at any input size; at the size it was built for the pooling is the identity.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch.nn.functional as F
from torch import Tensor, nn


class FeatureMixer(nn.Module):
    """One residual mixer over the ``N`` positions: ``x + shrink(relu(expand(norm(x))))``."""

    def __init__(self, positions: int, mlp_ratio: float = 1.0) -> None:
        super().__init__()
        hidden = int(positions * mlp_ratio)
        self.norm = nn.LayerNorm(positions)
        self.expand = nn.Linear(positions, hidden)
        self.shrink = nn.Linear(hidden, positions)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.shrink(F.relu(self.expand(self.norm(x))))


class MixVPR(nn.Module):
    """MixVPR: ``(B, dim, h, w)`` -> L2-normalised ``(B, out_channels * out_rows)``.

    Args:
        dim: input channels (the backbone's ``out_channels``).
        grid: ``(h, w)`` of the map the mixers are sized for (see the module docstring).
        out_channels: channels after the channel projection (paper: 1024).
        out_rows: rows after the row projection (paper: 4).
        mix_depth: feature mixers (paper: 4).
        mlp_ratio: hidden width of a mixer, as a multiple of ``h x w`` (paper: 1).
    """

    name: ClassVar[str] = "mixvpr"

    def __init__(
        self,
        dim: int,
        grid: tuple[int, int] = (20, 20),
        out_channels: int = 512,
        out_rows: int = 4,
        mix_depth: int = 4,
        mlp_ratio: float = 1.0,
    ) -> None:
        super().__init__()
        self.dim, self.grid, self.mlp_ratio = dim, (int(grid[0]), int(grid[1])), float(mlp_ratio)
        positions = self.grid[0] * self.grid[1]
        self.mixer = nn.Sequential(*(FeatureMixer(positions, mlp_ratio) for _ in range(mix_depth)))
        self.channel_projection = nn.Linear(dim, out_channels)
        self.row_projection = nn.Linear(positions, out_rows, bias=False)

    @property
    def arguments(self) -> dict[str, Any]:
        """What rebuilds this layer (besides ``dim``): a bundle's record."""
        return {
            "grid": list(self.grid),
            "out_channels": self.channel_projection.out_features,
            "out_rows": self.row_projection.out_features,
            "mix_depth": len(self.mixer),
            "mlp_ratio": self.mlp_ratio,
        }

    @property
    def output_dim(self) -> int:
        return self.channel_projection.out_features * self.row_projection.out_features

    def forward(self, x: Tensor) -> Tensor:
        if tuple(x.shape[-2:]) != self.grid:
            x = F.adaptive_avg_pool2d(x, self.grid)
        rows = self.mixer(x.flatten(2))  # (B, C, N)
        channels = self.channel_projection(rows.transpose(1, 2)).transpose(1, 2)  # (B, C', N)
        return F.normalize(self.row_projection(channels).flatten(1), dim=1)  # (B, C' * R)
