"""FusionNet: the Triplet Loss NN of Hybrid-VL_FL (thesis Section 3.5.2, Fig. 3.16).

Fig. 3.16 lists 11 layers: image input 1x32768 ('zerocenter' normalisation) →
conv_1 "5 1x200x1 convolutions with stride [1 1]" → ReLU → max pool 1x20 with stride
[1 10] → conv_2 "10 1x30x5 convolutions" → ReLU → 40 % dropout → fc_1 12000 → ReLU →
fc_2 1024 → triplet-loss output. We read "conv 5@200" as **5 filters of width 200**
(the weights are 1x200x1x5 and the activations 1x32569x5, i.e. 32768 - 200 + 1
positions of 5 channels), all strides 1 except the pool's 10 and no padding, as the
figure states. So for the thesis's 32K input (SD 16K ‖ LD 16K) the shapes are
32768 → 32569x5 → 3255x5 → 3226x10 → 32260 → 12000 → 1024, and fc_1 alone holds
387 M of the "nearly 400 million" learnables. Weights are Glorot (xavier-uniform)
initialised as in the thesis, biases zero (MATLAB's default). The 'zerocenter' input
normalisation subtracts the mean training input, a buffer set by
:meth:`FusionNet.set_input_mean`. The output is L2-normalised, like the SD and LD
descriptors it replaces in the ANN search.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.errors import SemlocInputError

Conv = tuple[int, int]  # (filters, width)
Pool = tuple[int, int]  # (width, stride)


def flattened_size(in_dim: int, conv1: Conv, pool: Pool, conv2: Conv) -> int:
    """Length of the conv_2 output, flattened (Fig. 3.16: 32768 → 32260).

    Valid (unpadded) convolutions of stride 1, then a max pool of ``pool = (width,
    stride)``, then a second valid convolution; PyTorch's floor rule for the pool.
    """
    after_conv1 = in_dim - conv1[1] + 1
    after_pool = (after_conv1 - pool[0]) // pool[1] + 1 if after_conv1 >= pool[0] else 0
    after_conv2 = after_pool - conv2[1] + 1
    if after_conv2 < 1:
        raise SemlocInputError(
            f"FusionNet: a {in_dim}-d input is too short for conv {conv1}, pool {pool}, "
            f"conv {conv2}"
        )
    return after_conv2 * conv2[0]


class FusionNet(nn.Module):
    """[SD ‖ LD] descriptors ``(B, in_dim)`` → fused, L2-normalised descriptors ``(B, out_dim)``.

    Args:
        in_dim: length of the concatenated input (32768 in the thesis).
        conv1: (filters, width) of conv_1 (5, 200).
        pool: (width, stride) of the max pool (20, 10).
        conv2: (filters, width) of conv_2 (10, 30).
        dropout: dropout probability after conv_2's ReLU (0.4).
        fc_hidden: width of fc_1 (12000).
        out_dim: width of fc_2, the fused descriptor (1024).
    """

    input_mean: Tensor  # a buffer

    def __init__(
        self,
        in_dim: int,
        conv1: Conv = (5, 200),
        pool: Pool = (20, 10),
        conv2: Conv = (10, 30),
        dropout: float = 0.4,
        fc_hidden: int = 12000,
        out_dim: int = 1024,
    ) -> None:
        super().__init__()
        self.in_dim, self.out_dim = int(in_dim), int(out_dim)
        self.flat_dim = flattened_size(self.in_dim, conv1, pool, conv2)
        self.register_buffer("input_mean", torch.zeros(self.in_dim))
        self.features = nn.Sequential(
            nn.Conv1d(1, conv1[0], conv1[1]),
            nn.ReLU(),
            nn.MaxPool1d(pool[0], stride=pool[1]),
            nn.Conv1d(conv1[0], conv2[0], conv2[1]),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Flatten(),
        )
        self.head = nn.Sequential(
            nn.Linear(self.flat_dim, fc_hidden), nn.ReLU(), nn.Linear(fc_hidden, out_dim)
        )
        self.reset_parameters()

    @classmethod
    def thesis(cls, in_dim: int = 32768) -> FusionNet:
        """Fig. 3.16 exactly: conv 5@200, pool 20/10, conv 10@30, dropout 0.4, FC 12000, FC 1024."""
        return cls(in_dim)

    @classmethod
    def compact(cls, in_dim: int) -> FusionNet:
        """The same 11-layer structure, sized for a CPU: conv 4@16, pool 20/10, conv 8@8,
        FC 512, FC 256."""
        return cls(in_dim, conv1=(4, 16), conv2=(8, 8), fc_hidden=512, out_dim=256)

    def reset_parameters(self) -> None:
        """Glorot (xavier-uniform) weights and zero biases for every conv and FC layer."""
        for layer in self.modules():
            if isinstance(layer, nn.Conv1d | nn.Linear):
                nn.init.xavier_uniform_(layer.weight)
                if layer.bias is not None:
                    nn.init.zeros_(layer.bias)

    def set_input_mean(self, descriptors: Tensor) -> None:
        """'zerocenter' normalisation: subtract the mean of training inputs ``(N, in_dim)``."""
        self.input_mean.copy_(descriptors.mean(0).to(self.input_mean))

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim != 2 or x.shape[1] != self.in_dim:
            raise SemlocInputError(
                f"FusionNet: expected (B, {self.in_dim}) descriptors, got {tuple(x.shape)}"
            )
        fused = self.head(self.features((x - self.input_mean)[:, None]))
        return F.normalize(fused, dim=1)
