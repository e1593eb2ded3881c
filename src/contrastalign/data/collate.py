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

The ego's own motion (``data/ego_motion.py``), in float32-safe relative form (T_max = the most
ego poses any sample carries; a sample without a trajectory gets one row, identity at dt = 0):
- ``lidar_motion`` (B, T_max, 4, 4) float32: at each carried ego time t_k, the ego-rigid LiDAR
  frame in the keyframe's (un-augmented) LiDAR frame, ``ego_motion.lidar_motion(sample, t_k)``;
  padded rows are identity.
- ``motion_dt`` (B, T_max) float32 seconds, t_k minus the LiDAR ``timestamp``; NaN-padded.
- ``cam_dt`` (B, 6) float32 seconds, ``(cam_timestamps - timestamp) / 1e6``.
``interpolate_motion`` and ``motion_lag_correction`` (below) evaluate them at any time.

Ground truth of a corruption, for diagnostics and training targets only; inference must never
read them:
- ``true_cam2lidar`` (B, 6, 4, 4) float32: the calibration the images were really captured
  with (``Sample.captured_cam2lidar``: ``cam2lidar`` unless a spatial corruption recorded one).
- ``true_cam_lag`` (B, 6) float32 seconds: how much earlier each camera really captured its
  images than ``cam_timestamps`` says (``Sample.true_cam_lag_s``; 0 where none).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import torch

from contrastalign.data.ego_motion import knot_motions
from contrastalign.data.sample import Sample

__all__ = ["Batch", "collate", "interpolate_motion", "motion_lag_correction"]


@dataclass
class Batch:
    """A collated batch; shapes and meanings in the module docstring. The ego-motion and
    ground-truth fields default to None so that a hand-built ``Batch`` needs none of them;
    ``true_cam2lidar`` and ``true_cam_lag`` are for diagnostics and training targets only."""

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
    lidar_motion: torch.Tensor | None = None
    motion_dt: torch.Tensor | None = None
    cam_dt: torch.Tensor | None = None
    true_cam2lidar: torch.Tensor | None = None
    true_cam_lag: torch.Tensor | None = None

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

    # Relative ego motion: composed in float64 here, so float32 keeps sub-mm precision.
    knots = [knot_motions(s.ego_poses, s.lidar2ego, s.ego2global) for s in samples]
    t_max = max(len(k) for k in knots)
    motion = np.tile(np.eye(4, dtype=np.float32), (B, t_max, 1, 1))
    motion_dt = np.full((B, t_max), np.nan, dtype=np.float32)
    for i, (s, k) in enumerate(zip(samples, knots)):
        motion[i, : len(k)] = k
        motion_dt[i, : len(k)] = 0.0 if s.ego_times is None else (s.ego_times - s.timestamp) / 1e6
    cam_dt = np.stack([(s.cam_timestamps - s.timestamp) / 1e6 for s in samples]).astype(np.float32)
    true_lag = np.stack(
        [np.zeros(len(s.cam_names)) if s.true_cam_lag_s is None else s.true_cam_lag_s for s in samples]
    ).astype(np.float32)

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
        lidar_motion=torch.from_numpy(motion),
        motion_dt=torch.from_numpy(motion_dt),
        cam_dt=torch.from_numpy(cam_dt),
        true_cam2lidar=torch.from_numpy(np.stack([s.captured_cam2lidar for s in samples]).astype(np.float32)),
        true_cam_lag=torch.from_numpy(true_lag),
    )


# ---------------------------------------------------------------------------- ego motion (torch)
# The torch twin of ``data/ego_motion.py``'s interpolation, on the collated relative motions.
_SMALL_ANGLE = 1e-6


def _so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (..., 3) -> (..., 3, 3) (Rodrigues; series near 0 so gradients stay finite)."""
    th2 = (w * w).sum(-1)
    small = th2 < _SMALL_ANGLE**2
    th = torch.sqrt(torch.where(small, torch.ones_like(th2), th2))
    a = torch.where(small, 1.0 - th2 / 6.0, torch.sin(th) / th)
    # (1 - cos θ) / θ² as 2 sin²(θ/2) / θ²: no cancellation at small θ in float32.
    b = torch.where(small, 0.5 - th2 / 24.0, 0.5 * (torch.sin(0.5 * th) / (0.5 * th)) ** 2)
    zero = torch.zeros_like(w[..., 0])
    K = torch.stack(
        [zero, -w[..., 2], w[..., 1], w[..., 2], zero, -w[..., 0], -w[..., 1], w[..., 0], zero], -1
    ).reshape(*w.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) -> rotation vectors (..., 3), through the quaternion (Shepperd's
    method, as ``geometry.transforms.matrix_to_quat``): accurate near 0 and near π."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = torch.stack(
        [
            torch.stack(
                [
                    1 + tr,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
                ],
                -1,
            ),
        ],
        -2,
    )  # (..., 4, 4): row k is 4 q_k (w, x, y, z)
    best = torch.diagonal(cand, dim1=-2, dim2=-1).argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    n = torch.linalg.vector_norm(v, dim=-1)
    small = n <= 0.5 * _SMALL_ANGLE
    # Both branches are evaluated: keep each finite where it is not taken (finite gradients).
    n_safe = torch.where(small, torch.ones_like(n), n)
    w_safe = torch.where(small, w, torch.ones_like(w))
    factor = torch.where(small, 2.0 / w_safe, 2.0 * torch.atan2(n_safe, w) / n_safe)
    return v * factor[..., None]


def interpolate_motion(lidar_motion: torch.Tensor, motion_dt: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """The relative LiDAR motion at relative times ``t`` (s, from the LiDAR timestamp).

    Args:
        lidar_motion: (B, T, 4, 4) knots (``Batch.lidar_motion``).
        motion_dt: (B, T) their times, s, increasing, NaN-padded at the end (``Batch.motion_dt``).
        t: (B, ...) query times, s.

    Returns (B, ..., 4, 4): between two knots the translation is linear and the rotation is
    ``R0 @ exp(s log(R0^T R1))`` (relative rotation vector scaled); outside the knots the two
    nearest are extrapolated (constant velocity and rotation rate); one knot is constant. The
    same rule as ``ego_motion.interpolate_poses``, which the NumPy tests hold it to. Differentiable
    in ``t`` (a lag estimator can descend on it) and in the knots.
    """
    if (
        lidar_motion.ndim != 4
        or lidar_motion.shape[-2:] != (4, 4)
        or motion_dt.shape != lidar_motion.shape[:2]
    ):
        raise ValueError(
            f"interpolate_motion needs lidar_motion (B, T, 4, 4) and motion_dt (B, T), got "
            f"{tuple(lidar_motion.shape)} and {tuple(motion_dt.shape)}"
        )
    B, T = motion_dt.shape
    if t.shape[:1] != (B,):
        raise ValueError(f"interpolate_motion needs t of shape (B={B}, ...), got {tuple(t.shape)}")
    query = t.reshape(B, -1).to(motion_dt.dtype)
    valid = ~torch.isnan(motion_dt)
    n = valid.sum(1, keepdim=True)  # (B, 1)
    if bool((n == 0).any()):
        raise ValueError("interpolate_motion: a sample has no valid knot (motion_dt all NaN)")
    times = torch.where(valid, motion_dt, torch.full_like(motion_dt, float("inf")))
    # right=True: a query at knot k gets s = 0 on [k, k+1], so the knots come back exactly.
    i1 = torch.searchsorted(times.contiguous(), query.contiguous(), right=True)
    i1 = torch.minimum(i1.clamp(min=1), n - 1)
    i0 = (i1 - 1).clamp(min=0)
    t0, t1 = torch.gather(times, 1, i0), torch.gather(times, 1, i1)
    span = t1 - t0
    single = span == 0  # one knot: i0 = i1 = 0
    s = torch.where(
        single, torch.zeros_like(query), (query - t0) / torch.where(single, torch.ones_like(span), span)
    )
    idx = lambda i: i[..., None, None].expand(*i.shape, 4, 4)  # noqa: E731
    P0 = torch.gather(lidar_motion, 1, idx(i0))
    P1 = torch.gather(lidar_motion, 1, idx(i1))
    R0 = P0[..., :3, :3]
    rel = _so3_log(R0.transpose(-1, -2) @ P1[..., :3, :3])
    R = R0 @ _so3_exp(s[..., None] * rel)
    p = P0[..., :3, 3] + s[..., None] * (P1[..., :3, 3] - P0[..., :3, 3])
    bottom = torch.zeros_like(P0[..., 3:, :])
    bottom[..., 3] = 1.0
    out = torch.cat([torch.cat([R, p[..., None]], -1), bottom], -2)
    return out.reshape(*t.shape, 4, 4)


def _invert_rigid(T: torch.Tensor) -> torch.Tensor:
    Rt = T[..., :3, :3].transpose(-1, -2)
    p = -(Rt @ T[..., :3, 3:])
    return torch.cat([torch.cat([Rt, p], -1), T[..., 3:, :]], -2)


def motion_lag_correction(
    lidar_motion: torch.Tensor, motion_dt: torch.Tensor, cam_dt: torch.Tensor, lag_s: torch.Tensor
) -> torch.Tensor:
    """(B, ..., 4, 4) ``M(t_c - lag) @ inv(M(t_c))``, the torch ``ego_motion.lag_correction_arrays``:
    the left-multiplier that moves a camera told ``cam2lidar`` at relative time ``cam_dt`` (s,
    ``Batch.cam_dt``) to where it was ``lag_s`` seconds earlier (``correction @ cam2lidar``).
    ``cam_dt`` and ``lag_s`` broadcast to (B, ...)."""
    t_c, lag = torch.broadcast_tensors(cam_dt.to(motion_dt.dtype), lag_s.to(motion_dt.dtype))
    M = interpolate_motion(lidar_motion, motion_dt, torch.stack([t_c - lag, t_c], 1))
    return M[:, 0] @ _invert_rigid(M[:, 1])
