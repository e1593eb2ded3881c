"""FPN neck: fuse backbone levels top-down into one map at the finest used stride.

``GeneralizedLSSFPN`` follows BEVFusion's neck of that name: starting from the coarsest level,
upsample (bilinear) to the next finer level, concatenate, then a 1x1 conv-BN-ReLU (lateral) and
a 3x3 conv-BN-ReLU (output), down to the finest level. Only that finest map is returned: it is
the one BEVFusion's view transform consumes (its other outputs go unused).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GeneralizedLSSFPN"]


def _conv_bn_relu(cin: int, cout: int, k: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class GeneralizedLSSFPN(nn.Module):
    """Top-down concat FPN.

    Args:
        in_channels: channels of the input levels, finest first (e.g. Swin-T's (192, 384, 768)).
        out_channels: channels of the output (BEVFusion: 256).

    forward: list of (N, in_channels[i], H_i, W_i), finest first -> (N, out_channels, H_0, W_0).
    With a single level it is a lateral 1x1 and an output 3x3 conv.
    """

    def __init__(self, in_channels: Sequence[int], out_channels: int = 256) -> None:
        super().__init__()
        self.in_channels = [int(c) for c in in_channels]
        if not self.in_channels:
            raise ValueError("GeneralizedLSSFPN needs at least one input level")
        self.out_channels = int(out_channels)
        L = len(self.in_channels)
        self.lateral_convs = nn.ModuleList()
        self.fpn_convs = nn.ModuleList()
        if L == 1:
            self.lateral_convs.append(_conv_bn_relu(self.in_channels[0], self.out_channels, 1))
            self.fpn_convs.append(_conv_bn_relu(self.out_channels, self.out_channels, 3))
        for i in range(L - 1):
            # The coarser input is the raw top level for the first fusion, a fused map after that.
            coarser = self.in_channels[i + 1] if i == L - 2 else self.out_channels
            self.lateral_convs.append(_conv_bn_relu(self.in_channels[i] + coarser, self.out_channels, 1))
            self.fpn_convs.append(_conv_bn_relu(self.out_channels, self.out_channels, 3))

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        if len(feats) != len(self.in_channels):
            raise ValueError(f"GeneralizedLSSFPN expects {len(self.in_channels)} levels, got {len(feats)}")
        if len(feats) == 1:
            return self.fpn_convs[0](self.lateral_convs[0](feats[0]))
        x = feats[-1]
        for i in range(len(feats) - 2, -1, -1):
            up = F.interpolate(x, size=feats[i].shape[-2:], mode="bilinear", align_corners=False)
            x = self.fpn_convs[i](self.lateral_convs[i](torch.cat([feats[i], up], 1)))
        return x
