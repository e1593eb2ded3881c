"""The sensor rig of the synthetic world: nuScenes scene-0061's LiDAR and 6 cameras.

``rig/nuscenes_scene0061.json`` (written by ``tools/extract_rig.py`` from the real tables)
holds each sensor's ``calibrated_sensor`` pose (sensor -> ego) and the camera intrinsics at the
native 1600 x 900. Intrinsics are *scaled* to the rendered image size (fx, cx by W / 1600; fy,
cy by H / 900), not cropped: the synthetic cameras see nuScenes' full field of view, with
non-square pixels when the aspect ratio differs. The world has one ego pose per frame, so
``cam2lidar = inv(lidar2ego) @ cam2ego`` is rigid.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contrastalign.classes import CAMERAS
from contrastalign.geometry.transforms import check_invertible, invert_rigid, make_transform, quat_to_matrix

__all__ = ["Rig", "DEFAULT_RIG_PATH", "load_rig"]

DEFAULT_RIG_PATH = Path(__file__).resolve().parent / "rig" / "nuscenes_scene0061.json"


@dataclass(frozen=True)
class Rig:
    """Sensor poses and intrinsics.

    Attributes:
        lidar2ego: (4, 4) LIDAR_TOP -> ego.
        cam2ego: (6, 4, 4) camera (OpenCV: x right, y down, z forward) -> ego, ``CAMERAS`` order.
        native_intrinsics: (6, 3, 3) at ``native_size``.
        native_size: (H, W) of the intrinsics, (900, 1600) for nuScenes.
        fingerprint: hash of the rig file, part of the cache key.
    """

    lidar2ego: np.ndarray
    cam2ego: np.ndarray
    native_intrinsics: np.ndarray
    native_size: tuple[int, int]
    fingerprint: str

    @property
    def cam2lidar(self) -> np.ndarray:
        """(6, 4, 4) camera -> LiDAR frame (through the ego frame)."""
        return invert_rigid(self.lidar2ego)[None] @ self.cam2ego

    def intrinsics(self, height: int, width: int) -> np.ndarray:
        """(6, 3, 3) intrinsics scaled to an ``height`` x ``width`` image."""
        if height <= 0 or width <= 0:
            raise ValueError(f"image size must be positive, got {height} x {width}")
        H0, W0 = self.native_size
        S = np.diag([width / W0, height / H0, 1.0])
        return S[None] @ self.native_intrinsics


def load_rig(path: str | Path = DEFAULT_RIG_PATH) -> Rig:
    """Read a rig JSON written by ``tools/extract_rig.py``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rig file {path} not found; regenerate it with tools/extract_rig.py")
    raw = path.read_bytes()
    data = json.loads(raw)
    by_channel = {s["channel"]: s for s in data["sensors"]}
    missing = [c for c in ("LIDAR_TOP", *CAMERAS) if c not in by_channel]
    if missing:
        raise ValueError(f"rig file {path} lacks sensors {missing}; regenerate it with tools/extract_rig.py")

    def pose(channel: str) -> np.ndarray:
        s = by_channel[channel]
        T = make_transform(quat_to_matrix(np.asarray(s["rotation"])), np.asarray(s["translation"]))
        check_invertible(T, f"{channel} sensor->ego pose in {path}")
        return T

    K = np.stack([np.asarray(by_channel[c]["camera_intrinsic"], dtype=np.float64) for c in CAMERAS])
    for c, k in zip(CAMERAS, K):
        check_invertible(k, f"{c} camera_intrinsic in {path}")
    size = data["native_image_size"]
    return Rig(
        lidar2ego=pose("LIDAR_TOP"),
        cam2ego=np.stack([pose(c) for c in CAMERAS]),
        native_intrinsics=K,
        native_size=(int(size["height"]), int(size["width"])),
        fingerprint=hashlib.blake2b(raw, digest_size=8).hexdigest(),
    )
