"""Lift-Splat-Shoot view transform (BEVFusion's ``LSSTransform``) and the camera geometry.

Frames (docs/architecture.md, "Frames"): images are augmented by ``post_rot``/``post_trans``
(original pixel -> augmented pixel); ``cam2lidar`` maps OpenCV camera coordinates to the
*un-augmented* LiDAR frame; ``lidar_aug`` maps that to the augmented LiDAR frame in which
points, boxes and the BEV grid live. Nothing here assumes an identity transform.

- ``depth_bins`` / ``make_frustum``: the frustum of augmented pixels ``(u', v', d)``, pixel grid
  ``linspace(0, W_img - 1, W_feat)`` x ``linspace(0, H_img - 1, H_feat)``, depths
  ``arange(*dbound)`` (D = 118 for BEVFusion's [1, 60, 0.5]).
- ``frustum_to_lidar``: frustum points -> augmented LiDAR frame (undo ``post_trans``, apply
  ``inv(post_rot)``, ``(u d, v d, d)``, ``cam2lidar_rot @ inv(K)``, ``+ cam2lidar_trans``,
  then ``lidar_aug``). ``post_rot`` is used as an affine map of homogeneous pixels, the
  inverse of ``project_points``' ``post_rot @ [u, v, 1] + post_trans``.
- ``project_points``: the inverse chain, augmented LiDAR points -> augmented pixels and depth.
- ``LSSTransform``: depth distribution x context features, sum-pooled into the BEV grid.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from contrastalign.config.choices import BevPool
from contrastalign.data.collate import Batch
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.camera.bev_pool import (
    POOL_IMPLS,
    PlanCache,
    PoolIndex,
    SplatPlan,
    metric_to_coords,
)
from contrastalign.models.camera.depth_loss import depth_bce_loss, depth_targets
from contrastalign.models.types import ViewTransformOutput

__all__ = [
    "LSSTransform",
    "depth_bins",
    "make_frustum",
    "frustum_to_lidar",
    "project_points",
    "project_batch_points",
    "bev_output_convs",
    "BEV_POOL_CHOICES",
]

# ``view_transform.bev_pool``: the pooling implementations, plus the fused depth x context splat.
BEV_POOL_CHOICES = (*sorted(POOL_IMPLS), "fused")


def depth_bins(dbound: Sequence[float], device: torch.device | str | None = None) -> torch.Tensor:
    """(D,) float32 frustum depths ``arange(dmin, dmax, step)`` (metres, camera z)."""
    dmin, dmax, step = (float(v) for v in dbound)
    if not (step > 0 and dmax > dmin > 0):
        raise ValueError(f"dbound must be [min > 0, max > min, step > 0], got {list(dbound)}")
    # float64 arange then cast: a float32 arange can gain or lose the last bin to rounding.
    return torch.arange(dmin, dmax, step, dtype=torch.float64, device=device).float()


def make_frustum(
    image_hw: tuple[int, int],
    feature_hw: tuple[int, int],
    dbound: Sequence[float],
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """(D, h, w, 3) frustum of augmented-image points ``(u', v', d)``.

    ``u'`` runs over ``linspace(0, W_img - 1, w)``, ``v'`` over ``linspace(0, H_img - 1, h)``
    (pixel centres at integer coordinates, OpenCV), ``d`` over ``depth_bins(dbound)``.
    """
    H_img, W_img = image_hw
    h, w = feature_hw
    ds = depth_bins(dbound, device)
    D = ds.numel()
    xs = torch.linspace(0, W_img - 1, w, device=device).view(1, 1, w).expand(D, h, w)
    ys = torch.linspace(0, H_img - 1, h, device=device).view(1, h, 1).expand(D, h, w)
    return torch.stack([xs, ys, ds.view(D, 1, 1).expand(D, h, w)], -1)


def frustum_to_lidar(
    frustum: torch.Tensor,
    intrinsics: torch.Tensor,
    cam2lidar: torch.Tensor,
    post_rot: torch.Tensor,
    post_trans: torch.Tensor,
    lidar_aug: torch.Tensor,
) -> torch.Tensor:
    """Augmented-image points ``(u', v', d)`` -> points in the augmented LiDAR frame.

    Args:
        frustum: (..., 3) points, shared by every camera (e.g. ``make_frustum``'s (D, h, w, 3)).
        intrinsics: (B, N, 3, 3); cam2lidar: (B, N, 4, 4); post_rot: (B, N, 3, 3);
        post_trans: (B, N, 3); lidar_aug: (B, 4, 4). See the module docstring for frames.

    Returns:
        (B, N, ..., 3) metric points, augmented LiDAR frame.
    """
    B, N = intrinsics.shape[:2]
    pts_shape = frustum.shape[:-1]
    f = frustum.reshape(1, 1, -1, 3).to(intrinsics.dtype)
    d = f[..., 2:3]
    # Undo the image augmentation on the homogeneous pixel, [u, v, 1] = inv(post_rot) @
    # ([u', v', 1] - post_trans), then scale by depth. This equals BEVFusion's
    # inv(post_rot) @ ((u', v', d) - post_trans) for its post_rot (zero third column above the
    # diagonal) and stays exact for any affine post_rot.
    pix = torch.cat([f[..., :2], torch.ones_like(d)], -1) - post_trans.reshape(B, N, 1, 3)
    p = pix @ torch.linalg.inv(post_rot).transpose(-1, -2)
    p = torch.cat([p[..., :2] * d, d.expand_as(p[..., 2:3])], -1)
    # One matrix per camera: augmentation rotation @ cam2lidar rotation @ inv(K).
    aug_rot = lidar_aug[:, None, :3, :3]
    combine = aug_rot @ cam2lidar[..., :3, :3] @ torch.linalg.inv(intrinsics)
    trans = (aug_rot @ cam2lidar[..., :3, 3:4]).squeeze(-1) + lidar_aug[:, None, :3, 3]
    out = p @ combine.transpose(-1, -2) + trans.reshape(B, N, 1, 3)
    return out.reshape(B, N, *pts_shape, 3)


def project_points(
    points: torch.Tensor,
    intrinsics: torch.Tensor,
    cam2lidar: torch.Tensor,
    post_rot: torch.Tensor,
    post_trans: torch.Tensor,
    lidar_aug: torch.Tensor,
    min_depth: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Augmented-LiDAR points -> augmented pixels and camera depth, for every camera.

    Chain: ``x_cam = inv(cam2lidar) inv(lidar_aug) p``; ``uvd = K x_cam``;
    ``(u, v) = uvd[:2] / uvd[2]``; ``(u', v') = (post_rot [u, v, 1] + post_trans)[:2]``.

    Args:
        points: (B, P, 3) xyz in the augmented LiDAR frame.
        intrinsics, cam2lidar, post_rot, post_trans: (B, N, ...) per camera; lidar_aug (B, 4, 4).
        min_depth: points with camera depth <= this are flagged as not in front.

    Returns:
        uv: (B, N, P, 2) augmented pixel coordinates (u right, v down; meaningless where not
            in front); depth: (B, N, P) camera z in metres; in_front: (B, N, P) bool.
    """
    B, N = intrinsics.shape[:2]
    lidar2cam = torch.linalg.inv(cam2lidar) @ torch.linalg.inv(lidar_aug)[:, None]
    proj = intrinsics @ lidar2cam[..., :3, :]  # (B, N, 3, 4)
    xyz = points[..., :3].to(intrinsics.dtype)
    uvd = xyz[:, None] @ proj[..., :3].transpose(-1, -2) + proj[..., 3].reshape(B, N, 1, 3)
    depth = uvd[..., 2]
    in_front = depth > min_depth
    uv1 = torch.cat(
        [uvd[..., :2] / depth.clamp(min=min_depth).unsqueeze(-1), torch.ones_like(depth)[..., None]], -1
    )
    uv = (uv1 @ post_rot.transpose(-1, -2) + post_trans.reshape(B, N, 1, 3))[..., :2]
    return uv, depth, in_front


def project_batch_points(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``project_points`` of a batch's LiDAR points into its cameras: ``(uv (B, 6, P, 2),
    depth (B, 6, P), valid (B, 6, P))``, valid = in front of the camera and a real point (not
    padding). The depth supervision and the depth branches' inputs all start from it."""
    uv, depth, in_front = project_points(
        batch.points[..., :3],
        batch.intrinsics,
        batch.cam2lidar,
        batch.post_rot,
        batch.post_trans,
        batch.lidar_aug,
    )
    return uv, depth, in_front & batch.points_mask[:, None, :]


def bev_output_convs(in_channels: int, out_channels: int, downsample: int) -> nn.Module:
    """Convs from the pooling grid to the output grid.

    ``downsample > 1``: BEVFusion's conv3x3-BN-ReLU, conv3x3 stride ``downsample``-BN-ReLU,
    conv3x3-BN-ReLU. ``downsample == 1``: identity, or a 1x1 conv-BN-ReLU when z was collapsed
    into more channels than ``out_channels`` (zbound with more than one bin).
    """
    if downsample > 1:
        return nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, stride=downsample, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )
    if in_channels != out_channels:
        return nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )
    return nn.Identity()


class LSSTransform(nn.Module):
    """Lift-Splat-Shoot: per feature pixel a depth distribution over D bins times C context
    channels, splatted by the frustum geometry into the BEV grid and sum-pooled.

    Input:  img_feats (B, 6, in_channels, h, w) at ``feature_stride``; a ``Batch`` with the
            calibration (``intrinsics``, ``cam2lidar``, ``post_rot``, ``post_trans``, ``lidar_aug``).
    Output: ``ViewTransformOutput`` with bev (B, out_channels, H, W) on the output grid
            (``xbound``/``ybound``; rows = y, columns = x, augmented LiDAR frame), depth
            (B, 6, D, h, w) probabilities, and ``loss_depth`` when depth supervision is on.

    Pooling runs on a grid ``downsample`` times finer than the output grid, then strided convs
    bring it to the output grid (BEVFusion: 0.3 m pooled, 0.6 m out).

    Args:
        in_channels: channels of the image features (the image encoder's ``out_channels``).
        out_channels: C, camera BEV channels (BEVFusion: 80).
        image_size: (H_img, W_img) model input size; batches must match it.
        feature_stride: image size / feature size (the encoder's ``stride``).
        xbound, ybound: output BEV grid ``[min, max, step]`` (metres).
        zbound: height bins ``[min, max, step]``; z is collapsed into channels.
        dbound: depth bins ``[min, max, step]`` (BEVFusion: [1, 60, 0.5], D = 118).
        downsample: pooling-grid refinement factor (1 or BEVFusion's 2).
        bev_pool: ``fast`` (cached ``index_add_``), ``fused`` (cached sparse splat of depth x
            context, no (P, C) volume), ``sort_interval`` or ``naive``.
        depth_loss_weight: weight of BEVDepth-style depth supervision from LiDAR (0 = off).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int = 80,
        image_size: Sequence[int] = (256, 704),
        feature_stride: int = 8,
        xbound: Sequence[float] = (-54.0, 54.0, 0.6),
        ybound: Sequence[float] = (-54.0, 54.0, 0.6),
        zbound: Sequence[float] = (-10.0, 10.0, 20.0),
        dbound: Sequence[float] = (1.0, 60.0, 0.5),
        downsample: int = 1,
        bev_pool: BevPool = BevPool.fast,
        depth_loss_weight: float = 0.0,
    ) -> None:
        super().__init__()
        if bev_pool not in BEV_POOL_CHOICES:
            raise ValueError(
                f"view_transform.bev_pool={bev_pool!r} is not an implementation; choose one of {list(BEV_POOL_CHOICES)}"
            )
        if int(downsample) < 1:
            raise ValueError(f"view_transform.downsample must be >= 1, got {downsample}")
        if int(feature_stride) < 1:
            raise ValueError(f"view_transform.feature_stride must be >= 1, got {feature_stride}")
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.feature_stride = int(feature_stride)
        self.feature_size = (
            -(-self.image_size[0] // self.feature_stride),
            -(-self.image_size[1] // self.feature_stride),
        )
        self.dbound = tuple(float(v) for v in dbound)
        self.D = int(depth_bins(self.dbound).numel())
        self.downsample = int(downsample)
        self.bev_pool = bev_pool
        self.depth_loss_weight = float(depth_loss_weight)
        self.grid = BEVGrid.from_bounds(xbound, ybound, zbound)
        # Cells ``downsample`` times smaller tile the same extent: H_pool = downsample * H.
        self.pool_grid = BEVGrid(
            (self.grid.xbound[0], self.grid.xbound[1], self.grid.xbound[2] / self.downsample),
            (self.grid.ybound[0], self.grid.ybound[1], self.grid.ybound[2] / self.downsample),
            self.grid.zbound,
        )
        self.depthnet = self._make_depthnet()
        self.bev_out = bev_output_convs(
            self.out_channels * self.pool_grid.Z, self.out_channels, self.downsample
        )
        self._pool_cache = PlanCache()

    # ---------------------------------------------------------------- overridable parts
    def _make_depthnet(self) -> nn.Module:
        """BEVFusion LSSTransform: one 1x1 conv to D depth logits + C context channels."""
        return nn.Conv2d(self.in_channels, self.D + self.out_channels, 1)

    def depth_and_context(self, x: torch.Tensor, batch: Batch) -> torch.Tensor:
        """(B*6, in_channels, h, w) image features -> (B*6, D + C, h, w) depth logits, context."""
        return self.depthnet(x)

    # ---------------------------------------------------------------- geometry + pooling
    def geometry(self, batch: Batch, feature_hw: tuple[int, int]) -> torch.Tensor:
        """(B, 6, D, h, w, 3) augmented-LiDAR position of every frustum point (no gradient)."""
        with torch.no_grad():
            fr = make_frustum(batch.image_size, feature_hw, self.dbound, device=batch.intrinsics.device)
            return frustum_to_lidar(
                fr.to(torch.float32),
                batch.intrinsics.float(),
                batch.cam2lidar.float(),
                batch.post_rot.float(),
                batch.post_trans.float(),
                batch.lidar_aug.float(),
            )

    def voxel_coords(self, batch: Batch, feature_hw: tuple[int, int]) -> torch.Tensor:
        """(B*6*D*h*w, 4) int64 pooling-grid voxels [b, z, y, x] of the frustum points."""
        geom = self.geometry(batch, feature_hw)
        return metric_to_coords(geom.reshape(geom.shape[0], -1, 3), self.pool_grid)

    def _calibration_key(self, batch: Batch, feature_hw: tuple[int, int]) -> tuple:
        return (
            batch.intrinsics,
            batch.cam2lidar,
            batch.post_rot,
            batch.post_trans,
            batch.lidar_aug,
            batch.image_size,
            tuple(feature_hw),
        )

    def splat(self, feats: torch.Tensor, batch: Batch, feature_hw: tuple[int, int]) -> torch.Tensor:
        """(B*6*D*h*w, C) frustum features -> (B, Z*C, H_pool, W_pool) sum-pooled BEV."""
        g = self.pool_grid
        B = batch.batch_size
        if self.bev_pool == "fast":
            index = self._pool_cache.get(
                self._calibration_key(batch, feature_hw),
                lambda: PoolIndex.from_coords(self.voxel_coords(batch, feature_hw), B, g.Z, g.H, g.W),
            )
            return index.pool(feats)
        coords = self.voxel_coords(batch, feature_hw)
        return POOL_IMPLS[self.bev_pool](feats, coords, B, g.Z, g.H, g.W)

    def splat_fused(self, depth: torch.Tensor, ctx: torch.Tensor, batch: Batch) -> torch.Tensor:
        """(B*6, D, h, w) depth probabilities, (B*6, C, h, w) context -> (B, Z*C, H_pool, W_pool),
        without the (B*6*D*h*w, C) volume."""
        g = self.pool_grid
        BN, D, h, w = depth.shape
        B = batch.batch_size

        def build() -> SplatPlan:
            coords = self.voxel_coords(batch, (h, w))
            # Frustum point (bn, d, y, x) reads context row (bn, y, x).
            pixel = torch.arange(BN * h * w, device=depth.device).view(BN, 1, h * w).expand(BN, D, h * w)
            return SplatPlan.from_coords(coords, pixel.reshape(-1), BN * h * w, B, g.Z, g.H, g.W)

        plan = self._pool_cache.get(self._calibration_key(batch, (h, w)), build)
        return plan.splat(depth.reshape(-1), ctx.permute(0, 2, 3, 1).reshape(BN * h * w, -1))

    # ---------------------------------------------------------------- forward
    def _check_inputs(self, img_feats: torch.Tensor, batch: Batch) -> None:
        if img_feats.ndim != 5 or img_feats.shape[2] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}: img_feats must be (B, 6, {self.in_channels}, h, w), "
                f"got {tuple(img_feats.shape)}"
            )
        if img_feats.shape[:2] != batch.intrinsics.shape[:2]:
            raise ValueError(
                f"{type(self).__name__}: img_feats has (B, cameras) = {tuple(img_feats.shape[:2])} but the batch "
                f"calibration has {tuple(batch.intrinsics.shape[:2])}"
            )
        if batch.image_size != self.image_size:
            raise ValueError(
                f"{type(self).__name__}: batch images are {batch.image_size} but view_transform.image_size is "
                f"{self.image_size}; set image.height/image.width to the model input size"
            )
        if tuple(img_feats.shape[-2:]) != self.feature_size:
            raise ValueError(
                f"{type(self).__name__}: image features are {tuple(img_feats.shape[-2:])} but image_size "
                f"{self.image_size} / feature_stride {self.feature_stride} gives {self.feature_size}; "
                "view_transform.feature_stride must equal the backbone's stride"
            )

    def forward(self, img_feats: torch.Tensor, batch: Batch) -> ViewTransformOutput:
        self._check_inputs(img_feats, batch)
        B, N, _, h, w = img_feats.shape
        x = self.depth_and_context(img_feats.flatten(0, 1), batch)
        depth = x[:, : self.D].softmax(1)  # (B*N, D, h, w)
        ctx = x[:, self.D : self.D + self.out_channels]
        # A zero-filled (missing) camera must not paint its bias features into the BEV.
        ctx = ctx * batch.image_valid.reshape(B * N, 1, 1, 1).to(ctx.dtype)
        if self.bev_pool == "fused":
            bev = self.splat_fused(depth, ctx, batch)
        else:
            # Build the volume directly in (B*N, D, h, w, C) order, the row order of the geometry.
            vol = depth.unsqueeze(-1) * ctx.permute(0, 2, 3, 1).contiguous().unsqueeze(1)
            bev = self.splat(vol.reshape(-1, self.out_channels), batch, (h, w))
        bev = self.bev_out(bev)
        losses: dict[str, torch.Tensor] = {}
        if self.training and self.depth_loss_weight > 0:
            losses["loss_depth"] = self.depth_loss_weight * self.depth_loss(depth, batch, (h, w))
        return ViewTransformOutput(bev=bev, depth=depth.view(B, N, self.D, h, w), losses=losses)

    def depth_loss(self, depth: torch.Tensor, batch: Batch, feature_hw: tuple[int, int]) -> torch.Tensor:
        """BCE of (B*6, D, h, w) depth probabilities against LiDAR one-hot bins (unweighted)."""
        uv, d, valid = project_batch_points(batch)
        target = depth_targets(uv, d, valid, batch.image_size, feature_hw, self.dbound)
        return depth_bce_loss(depth, target)
