"""GraphBEV's GlobalAlign and the GraphBEV fusion (``fusion=graphbev``).

GlobalAlign (GraphBEV, Sec. 3.3) predicts a dense BEV offset (flow) from
``cat(camera_bev, lidar_bev)`` and warps the camera BEV with it, so that a globally misplaced
camera BEV lands on the LiDAR BEV before the ConvFuser.

Conventions (all BEV tensors (B, C, H, W), rows = y, columns = x; geometry/grid.py):
- offset: (B, 2, H, W) in *cells*, channel 0 along columns (x), channel 1 along rows (y).
- warp (``warp_bev``): backward sampling at the identity grid plus the offset,
  ``warped[:, :, i, j] = bev[:, :, i + offset_y, j + offset_x]``, bilinear, zeros outside,
  ``grid_sample(align_corners=False)`` with the identity at cell centres (geometry/grid.py's
  ``metric_to_normalized`` convention). A feature at cell p therefore moves to p - offset.
  GraphBEV's released code passed the offset itself as the sampling grid (absolute
  coordinates), which is not a warp; this module adds it to the identity.
- training supervision: before GlobalAlign the camera BEV is shifted by a known random global
  translation ``s`` (per sample, uniform in [-max_shift_cells, max_shift_cells] cells per axis,
  continuous), applied with the same ``warp_bev`` (offset ``-s``, so content moves by +s; not
  ``torch.roll``, which would wrap the far edge around). The offset that undoes it is ``+s``
  at every cell: ``loss_global_align = weight * mean |offset - s|`` (L1 over cells and both
  axes). The paper's released code defines an MSE loss it never calls. In eval no shift is applied.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from contrastalign.models.fusion.concat import ConvFuser, Fusion, check_dropout, drop_camera
from contrastalign.models.types import FusionOutput

__all__ = ["GraphBEVFusion", "GlobalAlign", "warp_bev", "identity_grid"]


def identity_grid(H: int, W: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(1, H, W, 2) ``grid_sample`` coordinates (x, y) of the cell centres (align_corners=False)."""
    xs = (torch.arange(W, device=device, dtype=dtype) * 2 + 1) / W - 1
    ys = (torch.arange(H, device=device, dtype=dtype) * 2 + 1) / H - 1
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], -1)[None]


def warp_bev(bev: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Backward-warp a (B, C, H, W) BEV by a (B, 2, H, W) offset in cells (x, y) (module docstring).

    ``warped[:, :, i, j] = bev[:, :, i + offset[:, 1, i, j], j + offset[:, 0, i, j]]``; bilinear,
    zeros outside the grid. A zero offset is the identity (up to float rounding).
    """
    B, _, H, W = bev.shape
    if offset.shape != (B, 2, H, W):
        raise ValueError(f"warp_bev: offset must be (B, 2, H, W) = {(B, 2, H, W)}, got {tuple(offset.shape)}")
    scale = torch.tensor([2.0 / W, 2.0 / H], device=bev.device, dtype=bev.dtype)
    grid = identity_grid(H, W, bev.device, bev.dtype) + offset.permute(0, 2, 3, 1).to(bev.dtype) * scale
    return F.grid_sample(bev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _conv_bn_relu(cin: int, cout: int, dilation: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


class GlobalAlign(nn.Module):
    """Learned BEV offset warping the camera BEV onto the LiDAR BEV.

    Input: camera_bev (B, C_cam, H, W), lidar_bev (B, C_lidar, H, W) on the same grid.
    Output of ``forward``: (warped camera BEV (B, C_cam, H, W), offset (B, 2, H, W) cells,
    losses ``{"loss_global_align": ...}`` in training, else empty).

    The offset net is 3x3 convs at dilations 1, 2, 4 and a 3x3 output conv: each output cell
    sees +-8 cells (``REACH``), so it can compare the two BEVs over any shift up to that.

    Args:
        camera_channels, lidar_channels: input widths.
        hidden_channels: offset net width (not given by the paper).
        max_shift_cells: training shift range, uniform in [-max, max] cells per axis; at most
            ``REACH``.
        loss_weight: weight of the L1 offset loss.
    """

    REACH = 8  # cells: (1 + 2 + 4 + 1) from the dilations of the four 3x3 convs

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        hidden_channels: int = 64,
        max_shift_cells: float = 3.0,
        loss_weight: float = 1.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= float(max_shift_cells) <= self.REACH:
            raise ValueError(
                f"fusion.max_shift_cells must be in [0, {self.REACH}] (the offset net sees +-{self.REACH} cells), "
                f"got {max_shift_cells}"
            )
        if int(hidden_channels) < 1:
            raise ValueError(f"fusion.offset_channels must be >= 1, got {hidden_channels}")
        if float(loss_weight) < 0:
            raise ValueError(f"fusion.align_loss_weight must be >= 0, got {loss_weight}")
        self.max_shift_cells = float(max_shift_cells)
        self.loss_weight = float(loss_weight)
        h = int(hidden_channels)
        self.offset_net = nn.Sequential(
            *_conv_bn_relu(int(camera_channels) + int(lidar_channels), h, 1),
            *_conv_bn_relu(h, h, 2),
            *_conv_bn_relu(h, h, 4),
            nn.Conv2d(h, 2, 3, padding=1),
        )
        # Start near the identity warp, so an untrained GlobalAlign does not scramble the camera
        # BEV; not exactly zero, so that every layer receives a gradient from the first step.
        nn.init.normal_(self.offset_net[-1].weight, std=1e-3)
        nn.init.zeros_(self.offset_net[-1].bias)

    def predict_offset(self, camera_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        """(B, 2, H, W) offset in cells (x, y) that maps ``camera_bev`` onto ``lidar_bev``."""
        return self.offset_net(torch.cat([camera_bev, lidar_bev], 1))

    def random_shift(self, batch_size: int, device, dtype) -> torch.Tensor:
        """(B, 2) training shifts in cells (x, y), uniform in [-max_shift_cells, max_shift_cells]."""
        return (torch.rand(batch_size, 2, device=device, dtype=dtype) * 2 - 1) * self.max_shift_cells

    def forward(
        self, camera_bev: torch.Tensor, lidar_bev: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        B, _, H, W = camera_bev.shape
        losses: dict[str, torch.Tensor] = {}
        shift = None
        if self.training:
            shift = self.random_shift(B, camera_bev.device, camera_bev.dtype)
            camera_bev = warp_bev(camera_bev, -shift[:, :, None, None].expand(B, 2, H, W))
        offset = self.predict_offset(camera_bev, lidar_bev)
        warped = warp_bev(camera_bev, offset)
        if shift is not None:
            losses["loss_global_align"] = self.loss_weight * (offset - shift[:, :, None, None]).abs().mean()
        return warped, offset, losses


class GraphBEVFusion(Fusion):
    """``fusion=graphbev``: GlobalAlign on the camera BEV, then BEVFusion's ConvFuser.

    LocalAlign lives in the view transform (``view_transform=graph_lss``, which this option's
    YAML selects). Input: camera_bev (B, C_cam, H, W), lidar_bev (B, C_lidar, H, W) on the
    same grid. Output: ``FusionOutput`` with bev (B, out_channels, H, W), ``loss_global_align``
    in training, and ``viz["global_offset"]`` (B, 2, H, W) cells in eval.

    Args:
        camera_channels, lidar_channels: passed by the detector.
        out_channels: ConvFuser output (BEVFusion: 256).
        global_align: False drops GlobalAlign (the ablation): ConvFuser on the camera BEV as is.
        offset_channels, max_shift_cells, align_loss_weight: ``GlobalAlign``'s.
        camera_dropout: training-time dropout of the (warped) camera BEV into the fuser
            (``concat.drop_camera``; 0 = GraphBEV).
    """

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        out_channels: int = 256,
        global_align: bool = True,
        offset_channels: int = 64,
        max_shift_cells: float = 3.0,
        align_loss_weight: float = 1.0,
        camera_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if int(camera_channels) < 1 or int(lidar_channels) < 1:
            raise ValueError(
                f"fusion=graphbev needs both BEVs, got camera_channels={camera_channels}, "
                f"lidar_channels={lidar_channels}"
            )
        self.out_channels = int(out_channels)
        self.camera_dropout = check_dropout(camera_dropout)
        self.align = (
            GlobalAlign(camera_channels, lidar_channels, offset_channels, max_shift_cells, align_loss_weight)
            if global_align
            else None
        )
        self.fuser = ConvFuser(int(camera_channels) + int(lidar_channels), self.out_channels)
        self.lidar_input = (int(camera_channels), int(camera_channels) + int(lidar_channels))

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        if camera_bev.shape[-2:] != lidar_bev.shape[-2:] or camera_bev.shape[0] != lidar_bev.shape[0]:
            raise ValueError(
                f"fusion=graphbev: camera BEV {tuple(camera_bev.shape)} and LiDAR BEV {tuple(lidar_bev.shape)} "
                "must share (B, H, W); grid.xbound/ybound and the LiDAR encoder's stride must give the same grid"
            )
        losses: dict[str, torch.Tensor] = {}
        viz: dict = {}
        if self.align is not None:
            camera_bev, offset, losses = self.align(camera_bev, lidar_bev)
            if not self.training:
                viz["global_offset"] = offset.detach()
        camera_bev = drop_camera(camera_bev, self.camera_dropout, self.training)
        return FusionOutput(bev=self.fuser(torch.cat([camera_bev, lidar_bev], 1)), losses=losses, viz=viz)
