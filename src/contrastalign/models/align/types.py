"""What an aligner reads (``AlignFrame``, one sample in NumPy) and returns (``AlignmentEstimate``).

An ``AlignFrame`` holds only what the model is *told* and what the sensors gave: the points,
the images, the told ``cam2lidar``, the intrinsics with the image augmentation folded in, the
timestamps and the ego's own motion. It has no field for the true calibration or the true lag,
so no aligner can read them (``AlignFrame.from_batch`` never touches ``Batch.true_cam2lidar``
or ``Batch.true_cam_lag``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contrastalign.classes import CAMERAS

__all__ = ["AlignFrame", "AlignmentEstimate"]


def pixel_maps(intrinsics: np.ndarray, post_rot: np.ndarray, post_trans: np.ndarray) -> np.ndarray:
    """(C, 3, 3) camera -> augmented pixel maps: ``[u', v', 1] = post_rot [u, v, 1] + post_trans``
    with ``[u, v, 1] ~ K x``, i.e. ``(post_rot + post_trans e3^T) K`` (exact for an affine
    ``post_rot``, whose third row is e3, as ``lss.project_points``)."""
    A = np.asarray(post_rot, dtype=np.float64).copy()
    A[:, :, 2] += np.asarray(post_trans, dtype=np.float64)
    return A @ np.asarray(intrinsics, dtype=np.float64)


@dataclass
class AlignFrame:
    """One sample as an aligner sees it (NumPy, float64 unless stated).

    points: (N, 5) ``(x, y, z, intensity, ring)`` in the *un-augmented* LiDAR frame.
    images: (C, H, W, 3) or (C, H, W), any real dtype in [0, 255] units, as the model sees them
        (after image augmentation).
    image_valid: (C,) bool; False for a missing (zero-filled) image.
    cam2lidar: (C, 4, 4) the told camera -> LiDAR calibration.
    pixel_maps: (C, 3, 3) camera -> image pixel map (intrinsics with the augmentation folded in).
    lidar_motion: (T, 4, 4) the ego-rigid LiDAR frame at times ``motion_dt`` (s, relative to the
        LiDAR timestamp), in the keyframe LiDAR frame (``data/ego_motion.py``); one identity row
        when the frame carries no ego motion.
    cam_dt: (C,) each camera's told timestamp minus the LiDAR's (s).
    """

    points: np.ndarray
    images: np.ndarray
    image_valid: np.ndarray
    cam2lidar: np.ndarray
    pixel_maps: np.ndarray
    lidar_motion: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    motion_dt: np.ndarray = field(default_factory=lambda: np.zeros(1))
    cam_dt: np.ndarray | None = None
    cam_names: tuple[str, ...] = CAMERAS
    token: str = ""

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64)
        if self.points.ndim != 2:
            self.points = self.points.reshape(0, 5)
        self.cam2lidar = np.asarray(self.cam2lidar, dtype=np.float64)
        self.pixel_maps = np.asarray(self.pixel_maps, dtype=np.float64)
        self.image_valid = np.asarray(self.image_valid, dtype=bool).reshape(-1)
        self.lidar_motion = np.asarray(self.lidar_motion, dtype=np.float64).reshape(-1, 4, 4)
        self.motion_dt = np.asarray(self.motion_dt, dtype=np.float64).reshape(-1)
        keep = np.isfinite(self.motion_dt)
        self.lidar_motion, self.motion_dt = self.lidar_motion[keep], self.motion_dt[keep]
        order = np.argsort(self.motion_dt, kind="stable")
        self.lidar_motion, self.motion_dt = self.lidar_motion[order], self.motion_dt[order]
        if len(self.motion_dt) == 0:
            self.lidar_motion, self.motion_dt = np.eye(4)[None], np.zeros(1)
        n = len(self.cam2lidar)
        self.cam_dt = np.zeros(n) if self.cam_dt is None else np.asarray(self.cam_dt, dtype=np.float64)

    @property
    def num_cameras(self) -> int:
        return len(self.cam2lidar)

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.images.shape[1]), int(self.images.shape[2])

    @classmethod
    def from_sample(cls, sample) -> AlignFrame:
        """From a ``data.sample.Sample`` (its told calibration; never ``true_cam2lidar``)."""
        from contrastalign.data.ego_motion import knot_motions

        pts = np.asarray(sample.points, dtype=np.float64).copy()
        inv_aug = np.linalg.inv(sample.lidar_aug)
        pts[:, :3] = pts[:, :3] @ inv_aug[:3, :3].T + inv_aug[:3, 3]
        if sample.ego_times is None:
            motion, dt = np.eye(4)[None], np.zeros(1)
        else:
            motion = knot_motions(sample.ego_poses, sample.lidar2ego, sample.ego2global)
            dt = (np.asarray(sample.ego_times) - sample.timestamp) / 1e6
        return cls(
            points=pts,
            images=sample.images,
            image_valid=sample.image_valid,
            cam2lidar=sample.cam2lidar,
            pixel_maps=pixel_maps(sample.intrinsics, sample.post_rot, sample.post_trans),
            lidar_motion=motion,
            motion_dt=dt,
            cam_dt=(np.asarray(sample.cam_timestamps) - sample.timestamp) / 1e6,
            cam_names=tuple(sample.cam_names),
            token=str(sample.token),
        )

    @classmethod
    def from_batch(cls, batch, i: int) -> AlignFrame:
        """Sample ``i`` of a collated ``Batch`` (told fields only: the ground-truth fields
        ``true_cam2lidar`` / ``true_cam_lag`` are not read)."""
        n = int(batch.points_mask[i].sum())
        pts = batch.points[i, :n].detach().cpu().double().numpy().copy()
        inv_aug = np.linalg.inv(batch.lidar_aug[i].detach().cpu().double().numpy())
        pts[:, :3] = pts[:, :3] @ inv_aug[:3, :3].T + inv_aug[:3, 3]
        images = (batch.images[i].detach().cpu().float().permute(0, 2, 3, 1).numpy() * 255.0).astype(
            np.float64
        )

        def arr(name):
            v = getattr(batch, name, None)
            return None if v is None else v[i].detach().cpu().double().numpy()

        motion, dt = arr("lidar_motion"), arr("motion_dt")
        meta = batch.meta[i] if batch.meta else {}
        return cls(
            points=pts,
            images=images,
            image_valid=batch.image_valid[i].detach().cpu().numpy(),
            cam2lidar=arr("cam2lidar"),
            pixel_maps=pixel_maps(arr("intrinsics"), arr("post_rot"), arr("post_trans")),
            lidar_motion=np.eye(4)[None] if motion is None else motion,
            motion_dt=np.zeros(1) if dt is None else dt,
            cam_dt=arr("cam_dt"),
            cam_names=tuple(meta.get("cam_names", CAMERAS)),
            token=str(meta.get("token", "")),
        )


@dataclass
class AlignmentEstimate:
    """One frame's estimate.

    cam2lidar: (C, 4, 4) the corrected calibration (what the model then uses).
    told: (C, 4, 4) the told calibration.
    lag_s: the estimated camera time offset (s; images taken ``lag_s`` before their timestamp),
        0 where none was estimated or accepted.
    confidence: (C,) in [0, 1]: the share of the camera's LiDAR edge points that lie on an image
        edge (within 1 px of its line) at ``cam2lidar``, scaled down below 20 such points; 0 for
        a camera the aligner could not use (no image, no points, no edges). A match rate, not a
        probability.
    accepted: (C,) bool: whether a spatial correction from the images was accepted for the
        camera (the structural step of an ``entries`` calibration is always applied).
    correction: (C, 6) the rigid correction ``(w, tau)`` (rad, m; ``params.py``) taking the
        structural estimate to ``cam2lidar``.
    structure: what the told calibration's rotation blocks said (``structure.classify_told``).
    scores: per-camera scores of the told and the final calibration (the fine level).
    warnings: what went wrong (bad input) or was skipped, in words.
    seconds: wall time of the estimate.
    """

    cam2lidar: np.ndarray
    told: np.ndarray
    lag_s: float
    confidence: np.ndarray
    accepted: np.ndarray
    correction: np.ndarray
    structure: str
    scores: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
