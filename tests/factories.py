"""Hand-built test inputs that do not depend on the synthetic world or nuScenes.

``make_sample`` builds a valid ``Sample`` with a simple 6-camera ring rig (cameras at 60°
steps, looking outwards, OpenCV frames), block-coloured images and random points/boxes.
"""

from __future__ import annotations

import numpy as np

from contrastalign.classes import CAMERAS
from contrastalign.data.sample import Sample


def ring_rig(image_hw=(96, 160), focal=None):
    """(intrinsics (6, 3, 3), cam2lidar (6, 4, 4)) of six outward cameras at 60° steps."""
    H, W = image_hw
    f = focal if focal is not None else W / (2 * np.tan(np.deg2rad(35)))
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    Ks, Ts = [], []
    for c in range(6):
        yaw = c * np.pi / 3
        # Camera optical axis (z) along the LiDAR direction (cos yaw, sin yaw, 0); camera x
        # to the right of it; camera y down.
        z = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        x = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], 1)
        T[:3, 3] = [0.5 * np.cos(yaw), 0.5 * np.sin(yaw), 1.6]
        Ks.append(K)
        Ts.append(T)
    return np.stack(Ks), np.stack(Ts)


def block_images(rng, image_hw=(96, 160), block=16):
    """(6, H, W, 3) uint8 images of random-coloured square blocks."""
    H, W = image_hw
    nb = (H // block + 1, W // block + 1)
    imgs = []
    for _ in range(6):
        colours = rng.integers(0, 256, size=(*nb, 3), dtype=np.uint8)
        img = np.repeat(np.repeat(colours, block, 0), block, 1)[:H, :W]
        imgs.append(img)
    return np.stack(imgs)


def make_sample(seed=0, image_hw=(96, 160), n_points=4000, n_boxes=6, token=None) -> Sample:
    rng = np.random.default_rng(seed)
    K, T = ring_rig(image_hw)
    boxes = np.zeros((n_boxes, 9))
    boxes[:, 0:2] = rng.uniform(-25, 25, size=(n_boxes, 2))
    boxes[:, 3:6] = rng.uniform([1.0, 0.8, 1.0], [5.0, 2.5, 2.5], size=(n_boxes, 3))
    boxes[:, 2] = boxes[:, 5] / 2 - 1.8
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, n_boxes)
    boxes[:, 7:9] = rng.normal(0, 3, size=(n_boxes, 2))
    pts = np.zeros((n_points, 5), dtype=np.float32)
    pts[:, 0:2] = rng.uniform(-30, 30, size=(n_points, 2))
    pts[:, 2] = rng.uniform(-2, 2, n_points)
    pts[:, 3] = rng.uniform(0, 1, n_points)
    pts[:, 4] = rng.integers(0, 32, n_points)
    # Put some points inside each box.
    per = n_points // (4 * n_boxes)
    for b in range(n_boxes):
        local = rng.uniform(-0.45, 0.45, size=(per, 3)) * boxes[b, 3:6]
        c, s = np.cos(boxes[b, 6]), np.sin(boxes[b, 6])
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        pts[b * per : (b + 1) * per, :3] = local @ R.T + boxes[b, :3]
    return Sample(
        points=pts,
        images=block_images(rng, image_hw),
        cam_names=CAMERAS,
        intrinsics=K,
        cam2lidar=T,
        cam_timestamps=np.full(6, 1_000_000),
        lidar2ego=np.eye(4),
        ego2global=np.eye(4),
        boxes=boxes,
        labels=rng.integers(0, 10, n_boxes),
        attributes=np.full(n_boxes, -1),
        instance_ids=np.arange(n_boxes),
        num_lidar_pts=np.full(n_boxes, per),
        timestamp=1_000_000,
        scene="test-scene",
        token=token or f"test-{seed}",
    )


def project_lidar(points_xyz, sample: Sample, cam: int):
    """Independent NumPy projection of augmented-LiDAR points into camera ``cam``'s augmented
    image: returns (uv (N, 2), depth (N,))."""
    p = np.c_[points_xyz, np.ones(len(points_xyz))]
    orig = p @ np.linalg.inv(sample.lidar_aug).T
    cam_pts = orig @ np.linalg.inv(sample.cam2lidar[cam]).T
    uvd = cam_pts[:, :3] @ sample.intrinsics[cam].T
    depth = uvd[:, 2]
    uv1 = np.c_[uvd[:, :2] / depth[:, None], np.ones(len(depth))]
    uv_aug = uv1 @ sample.post_rot[cam].T + sample.post_trans[cam]
    return uv_aug[:, :2], depth
