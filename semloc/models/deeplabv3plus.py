"""DeepLabV3+ (Chen et al., 2018) with a MobileNetV2 encoder in plain ``torch.nn``.

The network ``segmentation_models_pytorch.DeepLabV3Plus(encoder_name="mobilenet_v2")``
builds, with smp's module names, so that every SegmentationNet's tensors load into it
unchanged: importing smp (and, through it, torchvision and ``torch._dynamo``) costs
about 3 s of a cold start on this CPU, and a zoo bundle only needs the forward pass.
:func:`semloc.models.segmentation.build_deeplabv3plus` builds this network instead of
smp's with ``implementation="torch"`` (what the zoo does when it loads a MobileNetV2
segmenter); training keeps smp. ``tests/test_segmentation.py`` checks the two give
the same logits for every depth and output stride.

Encoder: MobileNetV2's features, read out at strides 2, 4, 8, 16 and 32 (features 1, 3,
6, 13, 18), the first ``depth`` of them; an output stride below 32 replaces the strides
of the stages after it with dilation. Decoder: the ASPP (a 1x1 branch, three separable
dilated 3x3 branches, image pooling; projected with dropout 0.5) on the deepest
features, upsampled to stride 4 and joined by 48 channels of the stride-4 features,
then a separable 3x3 convolution and the 1x1 classifier, upsampled 4x.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.models.mobilenet_v2 import HEAD_CHANNELS, mobilenet_v2_features

READ_OUT = (1, 3, 6, 13, 18)  # the features whose outputs the decoder may read
CHANNELS = (3, 16, 24, 32, 96, HEAD_CHANNELS)  # of the input and of each read-out
DILATED_STAGES = {16: slice(7, 14), 32: slice(14, 19)}  # stride -> its features
HIGH_RES_CHANNELS = 48  # the paper's reduction of the stride-4 features
ASPP_DROPOUT = 0.5


class MobileNetV2Encoder(nn.Module):
    """The first ``depth`` read-outs of MobileNetV2 (features beyond the last are not
    built), the stages after ``output_stride`` dilated instead of strided."""

    def __init__(self, depth: int, output_stride: int) -> None:
        super().__init__()
        self.depth = depth
        self.output_stride = min(output_stride, 2**depth)
        self.features = mobilenet_v2_features(READ_OUT[depth - 1] + 1)
        for stride, stage in DILATED_STAGES.items():
            if stride > output_stride:
                for conv in self.features[stage].modules():
                    if isinstance(conv, nn.Conv2d):
                        rate = stride // output_stride
                        conv.stride, conv.dilation = (1, 1), (rate, rate)
                        conv.padding = ((conv.kernel_size[0] // 2) * rate,) * 2

    def forward(self, x: Tensor) -> list[Tensor]:
        """The input and the ``depth`` read-outs, shallowest first."""
        outputs = [x]
        for i, module in enumerate(self.features):
            x = module(x)
            if i in READ_OUT:
                outputs.append(x)
        return outputs


def _conv_bn_relu(conv: nn.Module, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.BatchNorm2d(channels), nn.ReLU())


def _separable(inp: int, out: int, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 (dilated) then pointwise 1x1, neither with a bias."""
    return nn.Sequential(
        nn.Conv2d(inp, inp, 3, padding=dilation, dilation=dilation, groups=inp, bias=False),
        nn.Conv2d(inp, out, 1, bias=False),
    )


class ImagePooling(nn.Sequential):
    """The ASPP's image-level branch: global average, 1x1 conv, spread back over the map."""

    def forward(self, x: Tensor) -> Tensor:
        return F.interpolate(
            super().forward(x), size=x.shape[-2:], mode="bilinear", align_corners=False
        )


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling with separable branches at ``rates``."""

    def __init__(self, inp: int, out: int, rates: Sequence[int]) -> None:
        super().__init__()
        self.convs = nn.ModuleList(
            [
                _conv_bn_relu(nn.Conv2d(inp, out, 1, bias=False), out),
                *(_conv_bn_relu(_separable(inp, out, rate), out) for rate in rates),
                ImagePooling(
                    nn.AdaptiveAvgPool2d(1), *_conv_bn_relu(nn.Conv2d(inp, out, 1, bias=False), out)
                ),
            ]
        )
        self.project = nn.Sequential(
            *_conv_bn_relu(nn.Conv2d(5 * out, out, 1, bias=False), out), nn.Dropout(ASPP_DROPOUT)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.project(torch.cat([branch(x) for branch in self.convs], dim=1))


class Decoder(nn.Module):
    """ASPP on the deepest features, fused with the stride-4 features (see above)."""

    def __init__(self, depth: int, output_stride: int, channels: int, rates: Sequence[int]) -> None:
        super().__init__()
        deepest = CHANNELS[depth]
        self.aspp = nn.Sequential(
            ASPP(deepest, channels, rates), *_conv_bn_relu(_separable(channels, channels), channels)
        )
        scale = 4 if output_stride == 16 and depth > 3 else 2
        self.up = nn.Upsample(scale_factor=scale, mode="bilinear", align_corners=True)
        self.block1 = _conv_bn_relu(
            nn.Conv2d(CHANNELS[2], HIGH_RES_CHANNELS, 1, bias=False), HIGH_RES_CHANNELS
        )
        self.block2 = _conv_bn_relu(_separable(HIGH_RES_CHANNELS + channels, channels), channels)

    def forward(self, features: list[Tensor]) -> Tensor:
        deep = self.up(self.aspp(features[-1]))
        return self.block2(torch.cat([deep, self.block1(features[2])], dim=1))


class DeepLabV3PlusMobileNetV2(nn.Module):
    """Images normalised for the encoder ``(B, 3, H, W)``, H and W multiples of
    ``encoder.output_stride`` -> class logits ``(B, classes, H, W)``."""

    def __init__(
        self,
        classes: int,
        encoder_depth: int = 5,
        encoder_output_stride: int = 16,
        decoder_channels: int = 256,
        decoder_atrous_rates: Sequence[int] = (12, 24, 36),
    ) -> None:
        super().__init__()
        self.encoder = MobileNetV2Encoder(encoder_depth, encoder_output_stride)
        self.decoder = Decoder(
            encoder_depth, encoder_output_stride, decoder_channels, decoder_atrous_rates
        )
        self.segmentation_head = nn.Sequential(
            nn.Conv2d(decoder_channels, classes, 1),
            nn.Upsample(scale_factor=4, mode="bilinear", align_corners=True),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.segmentation_head(self.decoder(self.encoder(x)))
