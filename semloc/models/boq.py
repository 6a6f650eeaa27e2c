"""BoQ: a bag of learnt queries attending over the feature map (Ali-bey et al., CVPR 2024).

The backbone's map is projected by a 3x3 convolution to ``proj_channels`` (``d``) and read
as ``N = h x w`` tokens (layer-normalised). Each of ``num_layers`` blocks

- refines the tokens with a transformer encoder layer (self-attention + MLP, post-norm);
- holds ``num_queries`` learnt query vectors, which first attend to each other
  (``q + SelfAttention(q)``, layer-normalised: for stable training) and then *cross-attend*
  over the block's tokens: ``softmax(q W_q (x W_k)^T / sqrt(d / heads)) x W_v``, per head,
  output-projected and layer-normalised. Each query thus pools the map by its own
  learnt attention, and the block outputs ``num_queries`` ``d``-vectors.

The ``num_layers x num_queries`` outputs are stacked and a linear map over them
(``-> row_dim``) gives a ``d x row_dim`` matrix, flattened channel by channel (index
``c * row_dim + r``) and L2-normalised: 16,384-d with the paper's ResNet-50 setting
(``d = 512``, 2 x 64 queries, ``row_dim = 32``). Works on a map of any size.
"""

from __future__ import annotations

from typing import ClassVar, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class QueryBlock(nn.Module):
    """Encoder layer over the tokens + learnt queries cross-attending over them."""

    def __init__(self, dim: int, num_queries: int, heads: int) -> None:
        super().__init__()
        self.encoder = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=4 * dim, dropout=0.0, batch_first=True
        )
        self.queries = nn.Parameter(nn.init.normal_(torch.empty(1, num_queries, dim)))
        self.query_attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.query_norm = nn.LayerNorm(dim)
        self.cross_attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.output_norm = nn.LayerNorm(dim)

    def forward(self, tokens: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, N, d)`` tokens -> (refined tokens ``(B, N, d)``, outputs ``(B, Q, d)``)."""
        tokens = self.encoder(tokens)
        q = self.queries.expand(len(tokens), -1, -1)
        q = self.query_norm(q + self.query_attention(q, q, q, need_weights=False)[0])
        out = self.cross_attention(q, tokens, tokens, need_weights=False)[0]
        return tokens, self.output_norm(out)


class BoQ(nn.Module):
    """BoQ: ``(B, dim, h, w)`` -> L2-normalised ``(B, proj_channels * row_dim)``.

    Args:
        dim: input channels (the backbone's ``out_channels``).
        proj_channels: token width ``d`` after the 3x3 projection (paper: 512 on ResNet-50).
        num_queries: learnt queries per block (paper: 64).
        num_layers: blocks (paper: 2).
        row_dim: outputs of the final linear map over the stacked queries (paper: 32).
        heads: attention heads (None: ``d // 64``, at least 1, as in the paper).
    """

    name: ClassVar[str] = "boq"

    def __init__(
        self,
        dim: int,
        proj_channels: int = 512,
        num_queries: int = 64,
        num_layers: int = 2,
        row_dim: int = 32,
        heads: int | None = None,
    ) -> None:
        super().__init__()
        self.dim = dim
        heads = heads if heads is not None else max(1, proj_channels // 64)
        self.input_projection = nn.Conv2d(dim, proj_channels, kernel_size=3, padding=1)
        self.input_norm = nn.LayerNorm(proj_channels)
        self.blocks = nn.ModuleList(
            QueryBlock(proj_channels, num_queries, heads) for _ in range(num_layers)
        )
        self.row_projection = nn.Linear(num_layers * num_queries, row_dim)

    @property
    def arguments(self) -> dict[str, int]:
        """What rebuilds this layer (besides ``dim``): a bundle's record."""
        blocks = cast(list[QueryBlock], list(self.blocks))
        return {
            "proj_channels": self.input_projection.out_channels,
            "num_queries": blocks[0].queries.shape[1],
            "num_layers": len(blocks),
            "row_dim": self.row_projection.out_features,
            "heads": blocks[0].cross_attention.num_heads,
        }

    @property
    def output_dim(self) -> int:
        return self.input_projection.out_channels * self.row_projection.out_features

    def forward(self, x: Tensor) -> Tensor:
        tokens = self.input_norm(self.input_projection(x).flatten(2).transpose(1, 2))
        outputs = []
        for block in self.blocks:
            tokens, out = block(tokens)
            outputs.append(out)
        stacked = torch.cat(outputs, dim=1).transpose(1, 2)  # (B, d, layers * Q)
        return F.normalize(self.row_projection(stacked).flatten(1), dim=1)
