"""The ``Sample``: one multi-sensor keyframe, in NumPy, in the LiDAR frame.

Every data source (the synthetic world, the nuScenes reader) produces ``Sample`` objects, every
transform maps ``Sample -> Sample``, and ``collate`` turns a list of them into a torch ``Batch``.

Frames and conventions (see ``geometry/transforms.py`` and ``geometry/boxes.py``):
- ``points`` and ``boxes`` are in the LiDAR frame *after* any LiDAR augmentation; ``lidar_aug``
  is that augmentation, so ``lidar_aug @ original_lidar_point = points``.
- ``cam2lidar[i]`` maps camera ``i`` (OpenCV frame) to the *original* (un-augmented) LiDAR
  frame, as BEVFusion's ``camera2lidar``; the model applies ``lidar_aug`` after it.
- ``post_rot[i]`` (3, 3) and ``post_trans[i]`` (3,) map original pixel coordinates to
  augmented ones: ``[u', v', 1] = post_rot @ [u, v, 1] + post_trans`` (BEVFusion's
  ``img_aug_matrix``, split).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from contrastalign.classes import CAMERAS, CLASSES

__all__ = ["Sample", "SampleError"]

NUM_CAMERAS = 6
POINT_DIM = 5  # x, y, z, intensity, ring


class SampleError(ValueError):
    """A sample failed validation; the message names the sample and the field."""


def _eye_stack(n: int, d: int) -> np.ndarray:
    return np.tile(np.eye(d, dtype=np.float64), (n, 1, 1))


# The calibration and augmentation fields, stored as float64 and required finite.
_FLOAT64_FIELDS = (
    "intrinsics",
    "cam2lidar",
    "lidar2ego",
    "ego2global",
    "post_rot",
    "post_trans",
    "lidar_aug",
)


@dataclass
class Sample:
    """One keyframe. Shapes: N points, M boxes, 6 cameras of H x W pixels.

    Attributes:
        points: (N, 5) float32, (x, y, z, intensity, ring) in the LiDAR frame.
        images: (6, H, W, 3) uint8 RGB, cameras in ``cam_names`` order.
        cam_names: the 6 camera names (``classes.CAMERAS`` order).
        intrinsics: (6, 3, 3) float64 pinhole matrices for the images as stored in ``images``
            before ``post_rot``/``post_trans`` (i.e. for the un-augmented pixel grid).
        cam2lidar: (6, 4, 4) float64 camera -> (un-augmented) LiDAR frame.
        cam_timestamps: (6,) int64 microseconds.
        lidar2ego: (4, 4) float64.
        ego2global: (4, 4) float64, the ego pose at the LiDAR timestamp.
        boxes: (M, 9) float64 ``(x, y, z, l, w, h, yaw, vx, vy)``; velocity may be NaN.
        labels: (M,) int64 indices into ``classes.CLASSES``.
        attributes: (M,) int64 indices into ``classes.ATTRIBUTES``, -1 for none.
        instance_ids: (M,) int64, stable across the frames of a scene.
        num_lidar_pts: (M,) int64 LiDAR points inside each box (0-point boxes are kept here and
            dropped by the evaluation, as nuScenes does).
        timestamp: int microseconds (LiDAR).
        scene: scene name.
        token: unique sample id.
        night: lighting flag, for the day/night breakdown.
        post_rot, post_trans: (6, 3, 3), (6, 3) image augmentation, identity by default.
        lidar_aug: (4, 4) LiDAR augmentation, identity by default.
        image_valid: (6,) bool; False where an image was missing and zero-filled.
        num_radar_pts: (M,) int64 radar points (nuScenes only, zeros otherwise); the
            devkit drops GT with zero LiDAR *and* radar points.
        true_cam2lidar: (6, 4, 4) float64 the calibration the images were really captured
            with, where a spatial misalignment tells the model another one (``cam2lidar``);
            None = ``cam2lidar`` is the truth.
        counterparts: (M, 3) float64 each GT object's *camera counterpart*: where the camera
            branch, given ``cam2lidar`` and the images as they are, places the object's
            centre, in the frame of ``boxes`` (``data/misalign.py:camera_counterparts``);
            NaN rows where unknown (e.g. a lagged nuScenes camera). None = at the box
            centres (the camera sees each object where it is). Use ``counterpart_centres``.
        ego_times: (T,) int64 microseconds (absolute, like ``timestamp``), strictly
            increasing: the times of ``ego_poses``. None = the only known ego pose is
            ``ego2global`` at ``timestamp``.
        ego_poses: (T, 4, 4) float64 ego -> global at each of ``ego_times`` (rigid); given
            with ``ego_times`` or not at all. What the frame itself carries (synthetic: the
            ego track at 20 Hz over ``max_lag_s``; nuScenes: the ego_pose table), never the
            ground truth of a corruption. ``data/ego_motion.py`` turns it into the motion of
            the keyframe's LiDAR frame (``lidar_motion``, ``camera_lag_correction``).
        true_cam_lag_s: (6,) float64 how many seconds *earlier* than ``cam_timestamps`` says
            each camera's images were really captured (a temporal corruption's truth); None
            = no lag. Ground truth for diagnostics and training targets: the model never
            reads it.
    """

    points: np.ndarray
    images: np.ndarray
    cam_names: tuple[str, ...]
    intrinsics: np.ndarray
    cam2lidar: np.ndarray
    cam_timestamps: np.ndarray
    lidar2ego: np.ndarray
    ego2global: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray
    instance_ids: np.ndarray
    num_lidar_pts: np.ndarray
    timestamp: int
    scene: str
    token: str
    night: bool = False
    post_rot: np.ndarray = field(default_factory=lambda: _eye_stack(NUM_CAMERAS, 3))
    post_trans: np.ndarray = field(default_factory=lambda: np.zeros((NUM_CAMERAS, 3)))
    lidar_aug: np.ndarray = field(default_factory=lambda: np.eye(4))
    image_valid: np.ndarray = field(default_factory=lambda: np.ones(NUM_CAMERAS, dtype=bool))
    num_radar_pts: np.ndarray | None = None
    true_cam2lidar: np.ndarray | None = None
    counterparts: np.ndarray | None = None
    ego_times: np.ndarray | None = None
    ego_poses: np.ndarray | None = None
    true_cam_lag_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._coerce()
        self.validate()

    # ------------------------------------------------------------------ helpers
    def _coerce(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float32)
        self.images = np.ascontiguousarray(self.images)
        self.cam_names = tuple(self.cam_names)
        for name in _FLOAT64_FIELDS:
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        self.cam_timestamps = np.asarray(self.cam_timestamps, dtype=np.int64)
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 9)
        for name in ("labels", "attributes", "instance_ids", "num_lidar_pts"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.int64).reshape(-1))
        if self.num_radar_pts is None:
            self.num_radar_pts = np.zeros(len(self.boxes), dtype=np.int64)
        self.num_radar_pts = np.asarray(self.num_radar_pts, dtype=np.int64).reshape(-1)
        self.image_valid = np.asarray(self.image_valid, dtype=bool).reshape(-1)
        if self.true_cam2lidar is not None:
            self.true_cam2lidar = np.asarray(self.true_cam2lidar, dtype=np.float64)
        if self.counterparts is not None:
            self.counterparts = np.asarray(self.counterparts, dtype=np.float64).reshape(-1, 3)
        if self.ego_times is not None:
            times = np.asarray(self.ego_times)
            if times.dtype.kind == "f" and not np.all(np.isfinite(times) & (times == np.round(times))):
                self._fail(
                    "ego_times", "must be whole microseconds (int64); round them before building the Sample"
                )
            if times.dtype.kind not in "iuf":
                self._fail("ego_times", f"has dtype {times.dtype}, expected int64 microseconds")
            self.ego_times = times.astype(np.int64).reshape(-1)
        if self.ego_poses is not None:
            self.ego_poses = np.asarray(self.ego_poses, dtype=np.float64)
        if self.true_cam_lag_s is not None:
            self.true_cam_lag_s = np.asarray(self.true_cam_lag_s, dtype=np.float64).reshape(-1)
        self.timestamp = int(self.timestamp)
        self.night = bool(self.night)

    def _fail(self, field_name: str, msg: str) -> None:
        raise SampleError(f"sample {self.token!r} (scene {self.scene!r}): field '{field_name}' {msg}")

    def _shape(self, name: str, expected: tuple) -> None:
        arr = getattr(self, name)
        ok = arr.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, arr.shape))
        if not ok:
            shown = tuple("*" if e is None else e for e in expected)
            self._fail(name, f"has shape {arr.shape}, expected {shown}")

    def validate(self) -> None:
        """Check shapes, dtypes, finiteness and invertible calibration. Raises ``SampleError``."""
        n_cam = NUM_CAMERAS
        self._shape("points", (None, 5))
        if not np.all(np.isfinite(self.points)):
            bad = int((~np.isfinite(self.points)).any(1).sum())
            self._fail("points", f"has {bad} non-finite rows; drop them before building the Sample")
        self._shape("images", (n_cam, None, None, 3))
        if self.images.dtype != np.uint8:
            self._fail("images", f"has dtype {self.images.dtype}, expected uint8")
        if len(self.cam_names) != n_cam:
            self._fail("cam_names", f"has {len(self.cam_names)} names, expected {n_cam}")
        self._shape("intrinsics", (n_cam, 3, 3))
        self._shape("cam2lidar", (n_cam, 4, 4))
        self._shape("cam_timestamps", (n_cam,))
        self._shape("lidar2ego", (4, 4))
        self._shape("ego2global", (4, 4))
        self._shape("post_rot", (n_cam, 3, 3))
        self._shape("post_trans", (n_cam, 3))
        self._shape("lidar_aug", (4, 4))
        self._shape("image_valid", (n_cam,))
        for name in _FLOAT64_FIELDS:
            if not np.all(np.isfinite(getattr(self, name))):
                self._fail(name, "has non-finite entries")
        for i, cam in enumerate(self.cam_names):
            for name in ("intrinsics", "cam2lidar", "post_rot"):
                M = getattr(self, name)[i]
                det = float(np.linalg.det(M))
                if not abs(det) > 1e-12 * max(float(np.abs(M).max()), 1e-12) ** M.shape[0]:
                    self._fail(name, f"for {cam} is not invertible (det={det:.3g}); check its calibration")
        for name in ("lidar2ego", "ego2global", "lidar_aug"):
            if abs(float(np.linalg.det(getattr(self, name)))) < 1e-12:
                self._fail(name, "is not invertible; check the calibration")
        if self.true_cam2lidar is not None:
            self._shape("true_cam2lidar", (n_cam, 4, 4))
            if not np.all(np.isfinite(self.true_cam2lidar)):
                self._fail("true_cam2lidar", "has non-finite entries")
        self._validate_ego_motion()
        if self.true_cam_lag_s is not None:
            self._shape("true_cam_lag_s", (n_cam,))
            if not np.all(np.isfinite(self.true_cam_lag_s)):
                self._fail("true_cam_lag_s", "has non-finite entries")
        m = len(self.boxes)
        if self.counterparts is not None and len(self.counterparts) != m:
            self._fail("counterparts", f"has length {len(self.counterparts)}, expected {m} (one per box)")
        if not np.all(np.isfinite(self.boxes[:, :7])):
            self._fail("boxes", "has non-finite position, size or yaw (only velocity may be NaN)")
        if m and np.any(self.boxes[:, 3:6] <= 0):
            self._fail("boxes", "has non-positive sizes")
        for name in ("labels", "attributes", "instance_ids", "num_lidar_pts", "num_radar_pts"):
            if len(getattr(self, name)) != m:
                self._fail(name, f"has length {len(getattr(self, name))}, expected {m} (one per box)")
        if m and (self.labels.min() < 0 or self.labels.max() >= len(CLASSES)):
            self._fail("labels", f"must lie in [0, {len(CLASSES)})")

    def _validate_ego_motion(self) -> None:
        if self.ego_times is None and self.ego_poses is None:
            return
        if self.ego_times is None or self.ego_poses is None:
            given, missing = (
                ("ego_poses", "ego_times") if self.ego_times is None else ("ego_times", "ego_poses")
            )
            self._fail(missing, f"is None but '{given}' is set; give both (or neither)")
        n = len(self.ego_times)
        if n == 0:
            self._fail("ego_times", "is empty; use None for no ego trajectory")
        if np.any(np.diff(self.ego_times) <= 0):
            self._fail("ego_times", "must be strictly increasing; sort them and drop duplicate times")
        self._shape("ego_poses", (n, 4, 4))
        P = self.ego_poses
        if not np.all(np.isfinite(P)):
            self._fail("ego_poses", "has non-finite entries")
        R = P[:, :3, :3]
        ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(initial=0.0)
        if (
            ortho > 1e-6
            or np.any(np.linalg.det(R) <= 0)
            or np.abs(P[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(initial=0.0) > 0
        ):
            self._fail("ego_poses", "must be rigid transforms (orthonormal rotation, last row 0 0 0 1)")

    # ------------------------------------------------------------------ API
    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the images."""
        return int(self.images.shape[1]), int(self.images.shape[2])

    @property
    def counterpart_centres(self) -> np.ndarray:
        """(M, 3) float64 the GT objects' camera counterparts (``counterparts``, or the box
        centres where none are recorded)."""
        if self.counterparts is None:
            return self.boxes[:, :3].copy()
        return self.counterparts.copy()

    @property
    def captured_cam2lidar(self) -> np.ndarray:
        """(6, 4, 4) the calibration the images were captured with (``true_cam2lidar`` or
        ``cam2lidar``)."""
        return self.cam2lidar if self.true_cam2lidar is None else self.true_cam2lidar

    @property
    def lidar2global(self) -> np.ndarray:
        """(4, 4) LiDAR (un-augmented) -> global."""
        return self.ego2global @ self.lidar2ego

    @property
    def ego_xy(self) -> np.ndarray:
        """(2,) ego position in the *LiDAR* frame (for the metric's ego distance), un-augmented."""
        ego_in_lidar = np.linalg.inv(self.lidar2ego) @ np.array([0.0, 0.0, 0.0, 1.0])
        return ego_in_lidar[:2]

    def replace(self, **changes) -> Sample:
        """A validated copy with some fields replaced."""
        return dataclasses.replace(self, **changes)

    @staticmethod
    def default_cam_names() -> tuple[str, ...]:
        return CAMERAS
