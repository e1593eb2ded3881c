"""The LiDAR branch: pillars -> PointPillars feature net -> BEV canvas -> SECOND + FPN.

``PillarEncoder.forward(batch) -> (B, out_channels, H, W)`` on the output BEV grid
(``grid.xbound``/``grid.ybound``, rows = y, columns = x, see ``geometry/grid.py``), from the
LiDAR-frame points ``batch.points`` (B, N, 5) ``(x, y, z, intensity, ring)`` and
``batch.points_mask``.

Geometry that must agree (checked in the constructor):
- the point-cloud range's x/y extent is the grid's extent;
- every backbone stage lands on the grid: ``pillar_size * S_i / upsample_strides[i]`` equals the
  grid cell for every stage ``i`` with cumulative stride ``S_i``;
- the pillar canvas is divisible by the largest cumulative stride.
With ``pillar_size = None`` the pillar size is derived from the grid cell and the strides.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.data.collate import Batch
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.bev_decoder import SECOND, SECONDFPN
from contrastalign.models.lidar.voxelize import Pillars, pillar_grid_shape, voxelize

__all__ = ["PillarFeatureNet", "scatter_pillars", "PillarEncoder"]

_TOL = 1e-5


class PillarFeatureNet(nn.Module):
    """PointPillars' PFN: per-point features -> Linear -> BN -> ReLU -> max over the pillar.

    Per-point input (C + 5 channels): the raw point (C: x, y, z, intensity, ring), its offset to
    the mean of its pillar's kept points (3) and its xy offset to the pillar's centre (2).
    BatchNorm statistics are taken over real points only (the flat layout has no padding).
    """

    def __init__(
        self,
        point_features: int,
        out_channels: int,
        point_cloud_range: Sequence[float],
        pillar_size: Sequence[float],
    ):
        super().__init__()
        self.point_features = int(point_features)
        self.out_channels = int(out_channels)
        # Geometry comes from the config, not from a checkpoint.
        origin = torch.tensor([float(point_cloud_range[0]), float(point_cloud_range[1])])
        self.register_buffer("origin", origin, persistent=False)
        self.register_buffer(
            "size", torch.tensor([float(pillar_size[0]), float(pillar_size[1])]), persistent=False
        )
        self.linear = nn.Linear(self.point_features + 5, self.out_channels, bias=False)
        self.norm = nn.BatchNorm1d(self.out_channels, eps=1e-3, momentum=0.01)

    def point_inputs(self, pillars: Pillars) -> Tensor:
        """(K, C + 5) decorated point features (see the class docstring)."""
        pts = pillars.points.float()
        P = pillars.num_pillars
        sums = pts.new_zeros(P, 3).index_add_(0, pillars.point_pillar, pts[:, :3])
        mean = sums / pillars.num_points.clamp(min=1).to(pts.dtype)[:, None]
        # coords are (batch, row, col): the centre is at col + 0.5 in x and row + 0.5 in y.
        centre = self.origin + (pillars.coords[:, [2, 1]].to(pts.dtype) + 0.5) * self.size
        return torch.cat(
            [pts, pts[:, :3] - mean[pillars.point_pillar], pts[:, :2] - centre[pillars.point_pillar]], 1
        )

    def forward(self, pillars: Pillars) -> Tensor:
        """``Pillars`` -> (P, out_channels) pillar features."""
        if pillars.points.shape[1] != self.point_features:
            raise ValueError(
                f"points have {pillars.points.shape[1]} features per point but the pillar encoder was built "
                f"with point_features={self.point_features}; set lidar.point_features to match"
            )
        h = self.linear(self.point_inputs(pillars))
        if self.training and h.shape[0] < 2:
            # Batch statistics need two values; an (almost) empty cloud uses the running ones.
            n = self.norm
            h = F.batch_norm(h, n.running_mean, n.running_var, n.weight, n.bias, False, 0.0, n.eps)
        else:
            h = self.norm(h)
        h = F.relu(h)
        index = pillars.point_pillar[:, None].expand(-1, self.out_channels)
        out = h.new_zeros(pillars.num_pillars, self.out_channels)
        return out.scatter_reduce(0, index, h, reduce="amax", include_self=False)


def scatter_pillars(features: Tensor, coords: Tensor, batch_size: int, grid_shape: tuple[int, int]) -> Tensor:
    """Place pillar features on a BEV canvas.

    Args:
        features: (P, C) pillar features.
        coords: (P, 3) int64 ``(batch, row, col)``, unique.
        batch_size: B.
        grid_shape: (ny, nx).

    Returns:
        (B, C, ny, nx), zeros where there is no pillar; rows = y, columns = x.
    """
    ny, nx = grid_shape
    C = features.shape[1]
    flat = coords[:, 0] * (ny * nx) + coords[:, 1] * nx + coords[:, 2]
    # Channel-major: each channel's row is scattered on its own, and the final (C, B) -> (B, C)
    # swap moves whole (ny, nx) planes. Scattering pillar-major into (B ny nx, C) instead needs a
    # transposing copy of the whole canvas, forward and backward (docs/performance.md).
    canvas = features.new_zeros(C, batch_size * ny * nx).index_copy(1, flat, features.t())
    return canvas.view(C, batch_size, ny, nx).transpose(0, 1).contiguous()


class PillarEncoder(nn.Module):
    """Pillars + PFN + scatter + SECOND + SECONDFPN: ``forward(batch) -> (B, out_channels, H, W)``.

    Args:
        point_cloud_range: [x_min, y_min, z_min, x_max, y_max, z_max] metres (``grid.point_cloud_range``).
        xbound, ybound: the output BEV grid ``[min, max, step]`` (``grid.xbound``/``grid.ybound``).
        pillar_size: (px, py) metres, or None to derive it from the grid cell and the strides.
        max_points_per_pillar, max_pillars: voxelisation limits (``models/lidar/voxelize.py`` rule).
        point_features: features per input point (5: x, y, z, intensity, ring).
        pfn_channels: PFN output channels (the canvas channels).
        backbone_channels, layer_nums, layer_strides: SECOND stages on the pillar canvas.
        fpn_channels, upsample_strides: SECONDFPN; ``out_channels = sum(fpn_channels)``.
    """

    def __init__(
        self,
        point_cloud_range: Sequence[float],
        xbound: Sequence[float],
        ybound: Sequence[float],
        pillar_size: Sequence[float] | None = None,
        max_points_per_pillar: int = 32,
        max_pillars: int = 30000,
        point_features: int = 5,
        pfn_channels: int = 64,
        backbone_channels: Sequence[int] = (64, 128, 256),
        layer_nums: Sequence[int] = (3, 5, 5),
        layer_strides: Sequence[int] = (2, 2, 2),
        fpn_channels: Sequence[int] = (128, 64, 64),
        upsample_strides: Sequence[float] = (1, 2, 4),
    ):
        super().__init__()
        self.grid = BEVGrid.from_bounds(xbound, ybound)
        self.point_cloud_range = [float(v) for v in point_cloud_range]
        backbone = SECOND(pfn_channels, backbone_channels, layer_nums, layer_strides)
        neck = SECONDFPN(backbone_channels, fpn_channels, upsample_strides)
        self.pillar_size = self._check_geometry(pillar_size, backbone.strides, neck.upsample)
        self.canvas_shape = pillar_grid_shape(self.point_cloud_range, self.pillar_size)
        self.max_points_per_pillar = int(max_points_per_pillar)
        self.max_pillars = int(max_pillars)
        self.pfn = PillarFeatureNet(point_features, pfn_channels, self.point_cloud_range, self.pillar_size)
        self.backbone = backbone
        self.neck = neck
        self.out_channels = neck.out_channels

    def _check_geometry(
        self, pillar_size: Sequence[float] | None, strides: list[int], upsample: list[Fraction]
    ) -> list[float]:
        pcr, g = self.point_cloud_range, self.grid
        if len(pcr) != 6:
            raise ValueError(
                f"lidar.point_cloud_range must have 6 values [x0, y0, z0, x1, y1, z1], got {pcr}"
            )
        for name, lo, hi, bound in (("x", pcr[0], pcr[3], g.xbound), ("y", pcr[1], pcr[4], g.ybound)):
            if abs(lo - bound[0]) > _TOL or abs(hi - bound[1]) > _TOL:
                raise ValueError(
                    f"lidar.point_cloud_range {name} extent [{lo}, {hi}] differs from the BEV grid's "
                    f"{name}bound [{bound[0]}, {bound[1]}]; the LiDAR BEV must cover the output grid exactly"
                )
        ratios = {Fraction(s) / u for s, u in zip(strides, upsample)}
        if len(ratios) != 1:
            raise ValueError(
                f"lidar backbone stages land on different resolutions (cumulative strides {strides}, "
                f"upsample_strides {[float(u) for u in upsample]}); make stride / upsample equal for every stage"
            )
        ratio = ratios.pop()
        derived = [g.dx / float(ratio), g.dy / float(ratio)]
        if pillar_size is None:
            size = derived
        else:
            size = [float(v) for v in pillar_size]
            if len(size) != 2 or any(abs(a - b) > _TOL for a, b in zip(size, derived)):
                raise ValueError(
                    f"lidar.pillar_size {size} with backbone stride / upsample = {float(ratio)} gives "
                    f"{[s * float(ratio) for s in size]} m cells, but the BEV grid has ({g.dx}, {g.dy}) m cells; "
                    f"use pillar_size {derived} (or null to derive it)"
                )
        ny, nx = pillar_grid_shape(pcr, size)
        smax = max(strides)
        if ny % smax or nx % smax:
            raise ValueError(
                f"the pillar canvas ({ny} x {nx}) is not divisible by the backbone's stride {smax}; "
                "change pillar_size, the grid or lidar.layer_strides"
            )
        return size

    def forward(self, batch: Batch) -> Tensor:
        """(B, N, 5) LiDAR-frame points -> (B, out_channels, grid.H, grid.W) LiDAR BEV."""
        pillars = voxelize(
            batch.points,
            batch.points_mask,
            self.point_cloud_range,
            self.pillar_size,
            self.max_points_per_pillar,
            self.max_pillars,
        )
        feats = self.pfn(pillars)
        canvas = scatter_pillars(feats, pillars.coords, batch.batch_size, self.canvas_shape)
        bev = self.neck(self.backbone(canvas))
        if tuple(bev.shape[-2:]) != (self.grid.H, self.grid.W):
            raise RuntimeError(
                f"LiDAR BEV is {tuple(bev.shape[-2:])} but the grid is {(self.grid.H, self.grid.W)}; "
                "the constructor checks should have prevented this"
            )
        return bev
