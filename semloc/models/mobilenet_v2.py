"""MobileNetV2's convolutional part (Sandler et al., 2018) in plain ``torch.nn``.

torchvision's ``mobilenet_v2().features``, rebuilt without importing torchvision:
importing torchvision imports ``torch._dynamo`` (through ``torchvision.ops``), about
2.4 s of every cold start on this CPU, and ``semloc localize`` needs only these few
modules. Module names, tensor names and shapes are torchvision's, so its ImageNet file
and every saved backbone load unchanged; a network built here is initialised with the
same random draws in the same order as torchvision's, so a seeded random init is the
same too (``tests/test_backbones.py`` checks both against torchvision itself).
"""

from __future__ import annotations

from torch import Tensor, nn

# (expansion t, output channels c, repeats n, first stride s): the paper's Table 2
INVERTED_RESIDUAL_SETTING = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
STEM_CHANNELS, HEAD_CHANNELS = 32, 1280
FEATURE_COUNT = 2 + sum(n for _, _, n, _ in INVERTED_RESIDUAL_SETTING)  # stem, 17 blocks, head


class ConvBNReLU6(nn.Sequential):
    """Convolution (no bias), batch norm, ReLU6: torchvision's ``Conv2dNormActivation``."""

    def __init__(
        self, inp: int, out: int, kernel_size: int = 3, stride: int = 1, groups: int = 1
    ) -> None:
        padding = (kernel_size - 1) // 2
        super().__init__(
            nn.Conv2d(inp, out, kernel_size, stride, padding, groups=groups, bias=False),
            nn.BatchNorm2d(out),
            nn.ReLU6(inplace=True),
        )
        self.out_channels = out


class InvertedResidual(nn.Module):
    """1x1 expansion (unless t = 1), 3x3 depthwise, linear 1x1 projection; the input is
    added back when the block keeps width and resolution (``use_res_connect``)."""

    def __init__(self, inp: int, out: int, stride: int, expand_ratio: int) -> None:
        super().__init__()
        hidden = int(round(inp * expand_ratio))
        self.stride = stride
        self.use_res_connect = stride == 1 and inp == out
        expand = [ConvBNReLU6(inp, hidden, kernel_size=1)] if expand_ratio != 1 else []
        self.conv = nn.Sequential(
            *expand,
            ConvBNReLU6(hidden, hidden, stride=stride, groups=hidden),
            nn.Conv2d(hidden, out, 1, 1, 0, bias=False),
            nn.BatchNorm2d(out),
        )
        self.out_channels = out

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv(x) if self.use_res_connect else self.conv(x)


def mobilenet_v2_features(end: int = FEATURE_COUNT) -> nn.Sequential:
    """``features[:end]`` of MobileNetV2 (width 1.0): 19 modules, stem, 17 inverted
    residual blocks and the 1280-channel head; randomly initialised as torchvision does."""
    layers: list[nn.Module] = [ConvBNReLU6(3, STEM_CHANNELS, stride=2)]
    inp = STEM_CHANNELS
    for t, c, n, s in INVERTED_RESIDUAL_SETTING:
        for i in range(n):
            layers.append(InvertedResidual(inp, c, s if i == 0 else 1, t))
            inp = c
    layers.append(ConvBNReLU6(inp, HEAD_CHANNELS, kernel_size=1))
    features = nn.Sequential(*layers)
    # torchvision also builds its classifier (its default init draws random numbers
    # after the convolutions'), then re-initialises every module in order
    classifier = nn.Linear(HEAD_CHANNELS, 1000)
    for m in (*features.modules(), classifier):
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, 0, 0.01)
    return features[:end]
