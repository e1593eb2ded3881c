"""The synthetic world: scenes from seeds, renders at any time, and ``Sample`` ground truth.

``SyntheticWorld`` ties the parts together. ``scene(seed, split, i)`` draws scene i of a split
(train and val scenes come from different keys, so they never coincide); ``render(scene, t,
noise_key)`` renders the LiDAR and/or the cameras at time t; ``sample(scene, frame, ...)``
builds the ``Sample`` of a keyframe with nuScenes-style ground truth in the LiDAR frame;
``ego_track(scene, frame)`` gives the ego poses a ``Sample`` carries (``Sample.ego_times`` /
``ego_poses``), which sources add after their cache.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.classes import CAMERAS
from contrastalign.config.world import WorldConfig
from contrastalign.data.sample import Sample
from contrastalign.data.synthetic.camera import CameraModel, CameraRender
from contrastalign.data.synthetic.lidar import LidarModel, LidarRender
from contrastalign.data.synthetic.primitives import Primitives
from contrastalign.data.synthetic.rig import Rig, load_rig
from contrastalign.data.synthetic.scene import Scene, generate_scene
from contrastalign.data.synthetic.seeding import rng_for, stable_hash
from contrastalign.geometry.boxes import count_points_in_boxes
from contrastalign.geometry.transforms import invert_rigid

__all__ = ["SyntheticWorld", "FrameRender", "GroundTruth", "count_box_points"]

# 2020-09-13T12:26:40Z: synthetic timestamps start here, scenes 1000 s apart.
_EPOCH_US = 1_600_000_000_000_000
_SCENE_SPACING_US = 1_000_000_000
_INSTANCES_PER_SCENE = 100_000
# Ego poses a Sample carries: at nuScenes' LIDAR_TOP rate, as its 20 Hz sweeps' ego poses give.
EGO_POSE_RATE_HZ = 20.0


@dataclass
class FrameRender:
    """Everything rendered at one instant (the lower-level output behind a ``Sample``).

    Attributes:
        time_s: scene time (s).
        ego2global, lidar2global: (4, 4) poses at ``time_s``.
        primitives: the scene's primitives at ``time_s`` (world frame); ``lidar.prim`` and
            ``cameras.prim`` index into it.
        lidar: the sweep, or None if not rendered.
        cameras: the 6 images and buffers, or None if not rendered.
    """

    time_s: float
    ego2global: np.ndarray
    lidar2global: np.ndarray
    primitives: Primitives
    lidar: LidarRender | None
    cameras: CameraRender | None


@dataclass
class GroundTruth:
    """Labelled boxes within the radius, LiDAR frame at the keyframe (M boxes)."""

    boxes: np.ndarray  # (M, 9) (x, y, z, l, w, h, yaw, vx, vy), velocity w.r.t. the ground
    labels: np.ndarray  # (M,)
    attributes: np.ndarray  # (M,)
    instance_ids: np.ndarray  # (M,)
    index: np.ndarray  # (M,) index of each box's object in the scene


def count_box_points(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(M,) points inside each box, by ``geometry.boxes.count_points_in_boxes`` (nuScenes'
    definition), applied per box to the points whose x lies within the box's bounding circle
    (found by binary search on x-sorted points): the same count, without the dense (M, N) test."""
    out = np.zeros(len(boxes), dtype=np.int64)
    if len(boxes) == 0 or len(points) == 0:
        return out
    order = np.argsort(points[:, 0], kind="stable")
    sorted_pts = points[order]
    xs = sorted_pts[:, 0]
    radius = np.hypot(boxes[:, 3], boxes[:, 4]) / 2 + 1e-3
    lo = np.searchsorted(xs, boxes[:, 0] - radius, "left")
    hi = np.searchsorted(xs, boxes[:, 0] + radius, "right")
    for k in range(len(boxes)):
        if hi[k] > lo[k]:
            out[k] = count_points_in_boxes(sorted_pts[lo[k] : hi[k]], boxes[k : k + 1])[0]
    return out


class SyntheticWorld:
    """Scenes and sensors for one world configuration and image size.

    Args:
        cfg: the world's knobs.
        image_size: (H, W) of the rendered images.
        rig: sensor rig; the packaged nuScenes scene-0061 rig by default.
    """

    def __init__(self, cfg: WorldConfig, image_size: tuple[int, int], rig: Rig | None = None) -> None:
        self.cfg = cfg
        self.rig = rig if rig is not None else load_rig()
        self.height, self.width = (int(v) for v in image_size)
        self.lidar = LidarModel(cfg)
        self.cameras = CameraModel(self.rig, self.height, self.width, cfg)

    # ------------------------------------------------------------------ scenes
    def scene(self, seed: int, split: str, index: int) -> Scene:
        """Scene ``index`` of ``split``; deterministic in (seed, split, index)."""
        return generate_scene(
            self.cfg,
            rng_for("scene", int(seed), str(split), int(index)),
            name=f"synthetic-{split}-s{seed}-{index:05d}",
            index=int(index),
            instance_base=int(index) * _INSTANCES_PER_SCENE,
            base_timestamp_us=_EPOCH_US + int(index) * _SCENE_SPACING_US,
        )

    # ------------------------------------------------------------------ rendering
    def render(
        self, scene: Scene, t: float, noise_key: tuple, lidar: bool = True, cameras: bool = True
    ) -> FrameRender:
        """Render ``scene`` at time ``t`` (s). Sensor noise is drawn from generators keyed by
        ``noise_key`` (one per sensor, so rendering one sensor never shifts the other's noise)."""
        ego2global = scene.ego2global(t)
        lidar2global = ego2global @ self.rig.lidar2ego
        prims = scene.primitives_at(t)
        lid = cam = None
        if lidar:
            lid = self.lidar.render(prims, scene.road, lidar2global, rng_for(*noise_key, "lidar"))
        if cameras:
            cam = self.cameras.render(
                prims, scene.road, lidar2global, scene.night, scene.sun, rng_for(*noise_key, "camera")
            )
        return FrameRender(float(t), ego2global, lidar2global, prims, lid, cam)

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self, scene: Scene, t: float, lidar2global: np.ndarray) -> GroundTruth:
        """Boxes of the objects within ``radius_m`` of the ego, in the LiDAR frame at ``t``."""
        world = scene.boxes_world(t)
        g2l = invert_rigid(lidar2global)
        R = g2l[:3, :3]
        centre = world[:, :3] @ R.T + g2l[:3, 3]
        heading = np.column_stack([np.cos(world[:, 6]), np.sin(world[:, 6]), np.zeros(len(world))]) @ R.T
        vel = np.column_stack([world[:, 7:9], np.zeros(len(world))]) @ R.T
        boxes = np.column_stack([centre, world[:, 3:6], np.arctan2(heading[:, 1], heading[:, 0]), vel[:, :2]])
        ego_xy = invert_rigid(self.rig.lidar2ego)[:2, 3]
        keep = np.flatnonzero(np.hypot(*(boxes[:, :2] - ego_xy).T) < self.cfg.radius_m)
        return GroundTruth(
            boxes[keep], scene.labels[keep], scene.attributes[keep], scene.instance_ids[keep], keep
        )

    def sample(self, scene: Scene, frame: int, noise_key: tuple, token: str) -> tuple[Sample, FrameRender]:
        """The ``Sample`` of keyframe ``frame`` and the render behind it."""
        t = scene.keyframe_time(frame)
        fr = self.render(scene, t, noise_key)
        gt = self.ground_truth(scene, t, fr.lidar2global)
        ts = scene.timestamp_us(t)
        sample = Sample(
            points=fr.lidar.points,
            images=fr.cameras.images,
            cam_names=CAMERAS,
            intrinsics=self.cameras.K,
            cam2lidar=self.rig.cam2lidar,
            cam_timestamps=np.full(len(CAMERAS), ts, dtype=np.int64),
            lidar2ego=self.rig.lidar2ego,
            ego2global=fr.ego2global,
            boxes=gt.boxes,
            labels=gt.labels,
            attributes=gt.attributes,
            instance_ids=gt.instance_ids,
            num_lidar_pts=count_box_points(fr.lidar.points, gt.boxes),
            timestamp=ts,
            scene=scene.name,
            token=token,
            night=scene.night,
        )
        return sample, fr

    def ego_track(self, scene: Scene, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(ego_times, ego_poses)`` of keyframe ``frame``: the scene's closed-form ego poses at
        20 Hz (nuScenes' LIDAR_TOP rate) over ``[t - max_lag_s, t]``, as a ``Sample`` carries them.
        Not part of ``sample()``: sources add it after their cache (``SyntheticSource``)."""
        return scene.ego_track(scene.keyframe_time(frame), self.cfg.max_lag_s, EGO_POSE_RATE_HZ)

    @staticmethod
    def token(seed: int, split: str, index: int) -> str:
        return stable_hash("token", int(seed), str(split), int(index))
