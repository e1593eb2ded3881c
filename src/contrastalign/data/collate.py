"""Collate ``Sample`` lists into a torch ``Batch``.

Shapes (B samples, N_max points, 6 cameras, H x W images, M_i boxes in sample i):
- ``points`` (B, N_max, 5) float32, zero-padded; ``points_mask`` (B, N_max) bool.
- ``images`` (B, 6, 3, H, W) float32 in [0, 1] (the model normalises).
- ``intrinsics`` (B, 6, 3, 3), ``cam2lidar`` (B, 6, 4, 4), ``post_rot`` (B, 6, 3, 3),
  ``post_trans`` (B, 6, 3), ``lidar_aug`` (B, 4, 4), all float32.
- ``gt_boxes`` list of (M_i, 9) float32; ``gt_labels`` list of (M_i,) int64.
- ``gt_counterparts`` list of (M_i, 3) float32: where the camera branch places each GT object
  (``Sample.counterparts``; the box centres on clean data, NaN where unknown).
- ``meta`` list of per-sample dicts of NumPy/Python values the evaluation needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import torch

from contrastalign.data.sample import Sample

__all__ = ["Batch", "collate"]


@dataclass
class Batch:
    points: torch.Tensor
    points_mask: torch.Tensor
    images: torch.Tensor
    intrinsics: torch.Tensor
    cam2lidar: torch.Tensor
    post_rot: torch.Tensor
    post_trans: torch.Tensor
    lidar_aug: torch.Tensor
    image_valid: torch.Tensor
    gt_boxes: list[torch.Tensor]
    gt_labels: list[torch.Tensor]
    meta: list[dict] = field(default_factory=list)
    gt_counterparts: list[torch.Tensor] | None = None

    def counterparts(self, i: int) -> torch.Tensor:
        """(M_i, 3) sample ``i``'s GT camera counterparts (its box centres if none were given)."""
        if self.gt_counterparts is None:
            return self.gt_boxes[i][:, :3]
        return self.gt_counterparts[i]

    @property
    def batch_size(self) -> int:
        return int(self.points.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.images.shape[-2]), int(self.images.shape[-1])

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.to(device, non_blocking=non_blocking)
            elif isinstance(v, list) and v and isinstance(v[0], torch.Tensor):
                v = [t.to(device, non_blocking=non_blocking) for t in v]
            out[f.name] = v
        return Batch(**out)

    def pin_memory(self) -> Batch:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.pin_memory()
            elif isinstance(v, list) and v and isinstance(v[0], torch.Tensor):
                v = [t.pin_memory() for t in v]
            out[f.name] = v
        return Batch(**out)

    def lidar2image(self) -> torch.Tensor:
        """(B, 6, 4, 4) augmented-LiDAR -> augmented-image projection.

        ``[u'·d, v'·d, d, 1]``-style: apply to homogeneous augmented LiDAR points, divide the
        first two rows by the third (depth) *after* the intrinsics and before ``post_rot``; use
        ``project_points`` in ``models/camera/lss.py`` for the full chain. Here we return
        ``K4 @ inv(cam2lidar) @ inv(lidar_aug)`` with ``K4`` the 4x4-padded intrinsics.
        """
        B, C = self.intrinsics.shape[:2]
        K4 = torch.eye(4, dtype=self.intrinsics.dtype, device=self.intrinsics.device).repeat(B, C, 1, 1)
        K4[..., :3, :3] = self.intrinsics
        lidar2cam = torch.linalg.inv(self.cam2lidar)
        aug_inv = torch.linalg.inv(self.lidar_aug)[:, None]
        return K4 @ lidar2cam @ aug_inv


def _meta(s: Sample) -> dict:
    return {
        "token": s.token,
        "scene": s.scene,
        "timestamp": s.timestamp,
        "night": s.night,
        "ego_xy": s.ego_xy,
        "lidar2ego": s.lidar2ego,
        "ego2global": s.ego2global,
        "lidar_aug": s.lidar_aug,
        "boxes": s.boxes,
        "labels": s.labels,
        "attributes": s.attributes,
        "instance_ids": s.instance_ids,
        "num_lidar_pts": s.num_lidar_pts,
        "num_radar_pts": s.num_radar_pts,
        "cam_names": s.cam_names,
    }


def collate(samples: list[Sample]) -> Batch:
    """Stack samples into a ``Batch`` (see the module docstring for shapes)."""
    if not samples:
        raise ValueError("collate got an empty list of samples")
    sizes = {s.image_size for s in samples}
    if len(sizes) != 1:
        raise ValueError(f"samples in one batch must share an image size, got {sorted(sizes)}")
    B = len(samples)
    n_max = max(1, max(len(s.points) for s in samples))
    points = np.zeros((B, n_max, 5), dtype=np.float32)
    mask = np.zeros((B, n_max), dtype=bool)
    for i, s in enumerate(samples):
        points[i, : len(s.points)] = s.points
        mask[i, : len(s.points)] = True
    images = np.stack([s.images for s in samples])  # (B, 6, H, W, 3) uint8
    images_t = torch.from_numpy(images).permute(0, 1, 4, 2, 3).float().div_(255.0)

    def stack(name: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples]).astype(np.float32))

    return Batch(
        points=torch.from_numpy(points),
        points_mask=torch.from_numpy(mask),
        images=images_t.contiguous(),
        intrinsics=stack("intrinsics"),
        cam2lidar=stack("cam2lidar"),
        post_rot=stack("post_rot"),
        post_trans=stack("post_trans"),
        lidar_aug=stack("lidar_aug"),
        image_valid=torch.from_numpy(np.stack([s.image_valid for s in samples])),
        gt_boxes=[torch.from_numpy(s.boxes.astype(np.float32)) for s in samples],
        gt_labels=[torch.from_numpy(s.labels.astype(np.int64)) for s in samples],
        meta=[_meta(s) for s in samples],
        gt_counterparts=[torch.from_numpy(s.counterpart_centres.astype(np.float32)) for s in samples],
    )
