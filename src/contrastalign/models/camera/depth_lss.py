"""BEVFusion's DepthLSSTransform: LSS whose depth net also sees the projected LiDAR depths.

The LiDAR points are projected into every image (``lss.project_points``) and rasterised into
a sparse depth image at image resolution (nearest point per pixel, 0 where none). ``dtransform``
(1x1 conv 1 -> 8, 5x5 stride-4 conv -> 32, 5x5 stride-2 conv -> 64, each with BN and ReLU)
brings it to the feature stride; it is concatenated with the image features and ``depthnet``
(two 3x3 conv-BN-ReLU and a 1x1 conv) predicts D depth logits and C context channels.

Subclasses change what the depth branch sees by overriding ``depth_inputs`` (returning
``depth_in_channels`` channels); GraphBEV's LocalAlign adds neighbour depths that way.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from contrastalign.data.collate import Batch
from contrastalign.models.camera.lss import LSSTransform, project_batch_points

__all__ = ["DepthLSSTransform", "sparse_depth_image", "image_pixel_index", "dtransform_strides"]


def image_pixel_index(
    uv: torch.Tensor, image_hw: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 2) augmented pixels -> nearest pixel (col, row) int64 and an on-image mask.

    Pixel centres sit at integer coordinates (OpenCV, and the frustum's ``linspace(0, W-1)``),
    so the pixel is ``round(u), round(v)``. BEVFusion truncates instead, half a pixel off.
    """
    H, W = image_hw
    u, v = uv[..., 0], uv[..., 1]
    col = torch.floor(torch.nan_to_num(u, nan=-1.0, posinf=-1.0, neginf=-1.0).clamp(-1, W) + 0.5).long()
    row = torch.floor(torch.nan_to_num(v, nan=-1.0, posinf=-1.0, neginf=-1.0).clamp(-1, H) + 0.5).long()
    on_image = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    return col, row, on_image


def sparse_depth_image(
    uv: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, image_hw: tuple[int, int]
) -> torch.Tensor:
    """Rasterise projected points into a depth image, keeping the nearest point per pixel.

    Args:
        uv: (B, N, P, 2) augmented pixels; depth: (B, N, P) metres; valid: (B, N, P) bool.
        image_hw: (H, W) of the (augmented) images.

    Returns:
        (B*N, 1, H, W) depth in metres, 0 where no valid point falls.
    """
    B, N, P = depth.shape
    H, W = image_hw
    col, row, on_image = image_pixel_index(uv, image_hw)
    keep = valid & on_image
    cam = torch.arange(B * N, device=depth.device).view(B, N, 1).expand(B, N, P)
    flat = (cam * H + row.clamp(0, H - 1)) * W + col.clamp(0, W - 1)
    img = torch.full((B * N * H * W,), float("inf"), dtype=depth.dtype, device=depth.device)
    img = img.scatter_reduce(0, flat[keep], depth[keep], reduce="amin", include_self=True)
    img = torch.where(torch.isfinite(img), img, torch.zeros_like(img))
    return img.view(B * N, 1, H, W)


def dtransform_strides(total_stride: int) -> list[int]:
    """Per-conv strides that bring the depth image to the feature stride.

    Factors of 4 first, then the remainder, at least two strided stages; 8 -> [4, 2] is
    BEVFusion's schedule, 16 -> [4, 4], 32 -> [4, 4, 2], 4 -> [4, 1].
    """
    s = int(total_stride)
    if s < 1 or s & (s - 1):
        raise ValueError(
            f"view_transform.feature_stride must be a power of two for DepthLSS, got {total_stride}"
        )
    strides: list[int] = []
    while s > 1:
        f = min(4, s)
        strides.append(f)
        s //= f
    while len(strides) < 2:
        strides.append(1)
    return strides


def _conv_bn_relu(cin: int, cout: int, k: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(True),
    ]


class DepthLSSTransform(LSSTransform):
    """LSS with a LiDAR-depth branch (BEVFusion's DepthLSSTransform). Shapes as ``LSSTransform``.

    Args (beyond ``LSSTransform``'s, which ``**kwargs`` passes on):
        depth_in_channels: channels of ``depth_inputs`` (1 = the sparse depth image).
        dtransform_channels: widths of the depth branch (BEVFusion: 8, 32, 64).
        depthnet_channels: width of the two 3x3 convs of ``depthnet`` (BEVFusion: the image
            feature channels, 256); None = ``in_channels``.
    """

    def __init__(
        self,
        in_channels: int,
        depth_in_channels: int = 1,
        dtransform_channels: Sequence[int] = (8, 32, 64),
        depthnet_channels: int | None = None,
        **kwargs,
    ) -> None:
        self.depth_in_channels = int(depth_in_channels)
        self.dtransform_channels = tuple(int(c) for c in dtransform_channels)
        if len(self.dtransform_channels) != 3:
            raise ValueError(
                f"view_transform.dtransform_channels must have 3 widths, got {list(dtransform_channels)}"
            )
        self.depthnet_channels = int(depthnet_channels) if depthnet_channels is not None else int(in_channels)
        super().__init__(in_channels, **kwargs)
        c1, c2, c3 = self.dtransform_channels
        strides = dtransform_strides(self.feature_stride)
        layers = _conv_bn_relu(self.depth_in_channels, c1, 1)
        layers += _conv_bn_relu(c1, c2, 5, strides[0])
        layers += _conv_bn_relu(c2, c3, 5, strides[1])
        for s in strides[2:]:
            layers += _conv_bn_relu(c3, c3, 5, s)
        self.dtransform = nn.Sequential(*layers)

    def _make_depthnet(self) -> nn.Module:
        c, m = self.in_channels + self.dtransform_channels[2], self.depthnet_channels
        return nn.Sequential(
            *_conv_bn_relu(c, m, 3),
            *_conv_bn_relu(m, m, 3),
            nn.Conv2d(m, self.D + self.out_channels, 1),
        )

    def depth_inputs(self, batch: Batch, img_hw: tuple[int, int]) -> torch.Tensor:
        """(B*6, depth_in_channels, H_img, W_img) inputs of the depth branch: the sparse depth image."""
        uv, depth, valid = project_batch_points(batch)
        return sparse_depth_image(uv, depth, valid, img_hw)

    def depth_and_context(self, x: torch.Tensor, batch: Batch) -> torch.Tensor:
        d = self.depth_inputs(batch, batch.image_size)
        if d.shape != (x.shape[0], self.depth_in_channels, *batch.image_size):
            raise ValueError(
                f"{type(self).__name__}.depth_inputs must return (B*6, {self.depth_in_channels}, "
                f"{batch.image_size[0]}, {batch.image_size[1]}), got {tuple(d.shape)}"
            )
        d = self.dtransform(d.to(x.dtype))
        if d.shape[-2:] != x.shape[-2:]:
            raise ValueError(
                f"{type(self).__name__}: the depth branch gives {tuple(d.shape[-2:])} but the image features are "
                f"{tuple(x.shape[-2:])}; view_transform.feature_stride must equal the backbone's stride"
            )
        return self.depthnet(torch.cat([x, d], 1))
