"""SECOND (2-D) backbone + SECONDFPN neck on BEV maps, as BEVFusion's ``decoder``.

``SECOND`` is a stack of stages; stage ``i`` is a 3x3 conv of stride ``layer_strides[i]``
followed by ``layer_nums[i]`` 3x3 convs, each Conv-BN-ReLU. ``SECONDFPN`` brings every stage to
one resolution (a transposed conv of kernel = stride ``u`` for ``u >= 1``, a strided conv of
kernel = stride ``1/u`` for ``u < 1``), each followed by BN-ReLU, and concatenates them.

BEVFusion's decoder on the fused 256-channel BEV: SECOND -> [128, 256], layer_nums [5, 5],
layer_strides [1, 2]; SECONDFPN -> [256, 256], upsample_strides [1, 2]; 512 output channels at
the input resolution. All maps are ``(B, C, H, W)``, rows = y, columns = x.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction

import torch
from torch import Tensor, nn

__all__ = ["SECOND", "SECONDFPN", "BEVDecoder", "build_bev_decoder", "stage_strides", "as_fraction"]


def as_fraction(value: float, what: str) -> Fraction:
    """An upsample stride such as 2, 1 or 0.5 as an exact fraction 1/n or n."""
    f = Fraction(float(value)).limit_denominator(64)
    if f <= 0 or (f.numerator != 1 and f.denominator != 1) or abs(float(f) - float(value)) > 1e-6:
        raise ValueError(f"{what} must be a positive integer or 1/n (e.g. 2, 1, 0.5), got {value}")
    return f


def stage_strides(layer_strides: Sequence[int]) -> list[int]:
    """Cumulative stride of every SECOND stage relative to its input."""
    out, s = [], 1
    for v in layer_strides:
        s *= int(v)
        out.append(s)
    return out


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


class SECOND(nn.Module):
    """Multi-stage 2-D conv backbone: (B, C_in, H, W) -> list of (B, out_channels[i], H/S_i, W/S_i)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: Sequence[int],
        layer_nums: Sequence[int],
        layer_strides: Sequence[int],
    ):
        super().__init__()
        if not (len(out_channels) == len(layer_nums) == len(layer_strides)) or not out_channels:
            raise ValueError(
                f"SECOND needs one out_channels, layer_nums and layer_strides entry per stage, got "
                f"{list(out_channels)}, {list(layer_nums)}, {list(layer_strides)}"
            )
        if any(int(s) < 1 for s in layer_strides) or any(int(n) < 0 for n in layer_nums):
            raise ValueError(
                f"layer_strides must be >= 1 and layer_nums >= 0, got {list(layer_strides)}, {list(layer_nums)}"
            )
        self.strides = stage_strides(layer_strides)
        blocks = []
        cin = int(in_channels)
        for cout, num, stride in zip(out_channels, layer_nums, layer_strides):
            layers = _conv_bn_relu(cin, int(cout), int(stride))
            for _ in range(int(num)):
                layers += _conv_bn_relu(int(cout), int(cout))
            blocks.append(nn.Sequential(*layers))
            cin = int(cout)
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = [int(c) for c in out_channels]

    def forward(self, x: Tensor) -> list[Tensor]:
        outs = []
        for block in self.blocks:
            x = block(x)
            outs.append(x)
        return outs


class SECONDFPN(nn.Module):
    """Resample every stage by ``upsample_strides[i]`` and concatenate: -> (B, sum(out_channels), H', W')."""

    def __init__(
        self, in_channels: Sequence[int], out_channels: Sequence[int], upsample_strides: Sequence[float]
    ):
        super().__init__()
        if not (len(in_channels) == len(out_channels) == len(upsample_strides)):
            raise ValueError(
                f"SECONDFPN needs one in_channels, out_channels and upsample_strides entry per stage, got "
                f"{list(in_channels)}, {list(out_channels)}, {list(upsample_strides)}"
            )
        self.upsample = [as_fraction(u, f"upsample_strides[{i}]") for i, u in enumerate(upsample_strides)]
        deblocks = []
        for cin, cout, u in zip(in_channels, out_channels, self.upsample):
            if u >= 1:
                k = int(u)
                conv: nn.Module = nn.ConvTranspose2d(int(cin), int(cout), k, stride=k, bias=False)
            else:
                k = u.denominator
                conv = nn.Conv2d(int(cin), int(cout), k, stride=k, bias=False)
            deblocks.append(nn.Sequential(conv, nn.BatchNorm2d(int(cout)), nn.ReLU(inplace=True)))
        self.deblocks = nn.ModuleList(deblocks)
        self.out_channels = sum(int(c) for c in out_channels)

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        ups = [deblock(f) for deblock, f in zip(self.deblocks, feats)]
        shapes = {tuple(u.shape[-2:]) for u in ups}
        if len(shapes) != 1:
            raise ValueError(
                f"SECONDFPN branches have different sizes {sorted(shapes)}; the BEV size must be divisible "
                "by every stage's cumulative stride"
            )
        return torch.cat(ups, 1)


class BEVDecoder(nn.Module):
    """SECOND + SECONDFPN on a BEV map, returning it at its input resolution.

    ``forward(bev (B, in_channels, H, W)) -> (B, out_channels, H, W)``; H and W must be divisible
    by the largest cumulative stride. Every stage must land on the input grid: cumulative stride
    ``S_i`` divided by ``upsample_strides[i]`` must be 1.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: Sequence[int] = (128, 256),
        layer_nums: Sequence[int] = (5, 5),
        layer_strides: Sequence[int] = (1, 2),
        fpn_out_channels: Sequence[int] = (256, 256),
        upsample_strides: Sequence[float] = (1, 2),
    ):
        super().__init__()
        self.backbone = SECOND(in_channels, out_channels, layer_nums, layer_strides)
        self.neck = SECONDFPN(out_channels, fpn_out_channels, upsample_strides)
        for i, (s, u) in enumerate(zip(self.backbone.strides, self.neck.upsample)):
            if Fraction(s) / u != 1:
                raise ValueError(
                    f"BEV decoder stage {i} has cumulative stride {s} but upsample_strides[{i}] = {float(u)}; "
                    f"set upsample_strides[{i}] = {s} so that every stage returns to the input grid"
                )
        self.max_stride = max(self.backbone.strides)
        self.in_channels = int(in_channels)
        self.out_channels = self.neck.out_channels

    def forward(self, bev: Tensor) -> Tensor:
        H, W = bev.shape[-2:]
        if H % self.max_stride or W % self.max_stride:
            raise ValueError(
                f"BEV decoder input is {H} x {W}, not divisible by its stride {self.max_stride}; "
                "change the grid or the decoder's layer_strides"
            )
        return self.neck(self.backbone(bev))


def build_bev_decoder(in_channels: int, spec: Mapping | None) -> BEVDecoder | None:
    """A ``BEVDecoder`` from a head's ``decoder`` config (a mapping of its keyword arguments), or None."""
    if spec is None:
        return None
    if not isinstance(spec, Mapping):
        raise TypeError(
            f"head.decoder must be a mapping of BEVDecoder arguments or null, got {type(spec).__name__}"
        )
    kwargs = {str(k): (v if isinstance(v, str | int | float) else list(v)) for k, v in spec.items()}
    try:
        return BEVDecoder(in_channels, **kwargs)
    except TypeError as e:
        raise TypeError(f"head.decoder has an unknown key ({e}); allowed: {BEV_DECODER_KEYS}") from e


BEV_DECODER_KEYS = ("out_channels", "layer_nums", "layer_strides", "fpn_out_channels", "upsample_strides")
