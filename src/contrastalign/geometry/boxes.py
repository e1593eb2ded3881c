"""Box conventions and conversions (NumPy).

Internal boxes are ``(M, 9)`` arrays in the LiDAR frame of the keyframe:
``(x, y, z, l, w, h, yaw, vx, vy)``

- ``(x, y, z)`` is the gravity centre (the geometric centre of the cuboid);
- ``l`` lies along the heading, ``w`` across it, ``h`` along +z;
- ``yaw`` is about +z with 0 along +x (mmdet3d 1.x LiDAR convention);
- ``(vx, vy)`` is the velocity in m/s, in the same frame.

nuScenes boxes are in the global frame, with ``size = (w, l, h)``, a quaternion
``rotation = (w, x, y, z)`` whose x-axis is the heading, and a global velocity.

Corner order follows the nuScenes devkit (``Box.corners``): the first four corners face
forward (+l/2), then the four at the back; within each group: (+w, +h), (-w, +h), (-w, -h),
(+w, -h).
"""

from __future__ import annotations

import numpy as np

from contrastalign.geometry.transforms import (
    matrix_to_quat,
    matrix_to_yaw,
    quat_to_matrix,
    rotation_z,
)

__all__ = [
    "BOX_DIM",
    "box_corners",
    "bev_corners",
    "points_in_boxes",
    "count_points_in_boxes",
    "nusc_to_lidar",
    "lidar_to_nusc",
    "transform_boxes",
    "wrap_angle",
    "aligned_iou_3d",
]

BOX_DIM = 9


def wrap_angle(a: np.ndarray, period: float = 2 * np.pi) -> np.ndarray:
    """Wrap angles into [-period/2, period/2)."""
    return (np.asarray(a) + period / 2) % period - period / 2


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(M, >=7) boxes -> (M, 8, 3) corners, in the devkit's order (see module docstring)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    l, w, h = boxes[:, 3:4], boxes[:, 4:5], boxes[:, 5:6]
    x = l / 2 * np.array([1, 1, 1, 1, -1, -1, -1, -1])
    y = w / 2 * np.array([1, -1, -1, 1, 1, -1, -1, 1])
    z = h / 2 * np.array([1, 1, -1, -1, 1, 1, -1, -1])
    local = np.stack([x, y, z], -1)  # (M, 8, 3)
    R = rotation_z(boxes[:, 6])  # (M, 3, 3)
    return np.einsum("mij,mkj->mki", R, local) + boxes[:, None, :3]


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(M, >=7) boxes -> (M, 4, 2) BEV footprint corners, counter-clockwise from front-left."""
    boxes = np.asarray(boxes, dtype=np.float64)
    l, w = boxes[:, 3:4], boxes[:, 4:5]
    x = l / 2 * np.array([1, -1, -1, 1])
    y = w / 2 * np.array([1, 1, -1, -1])
    c, s = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    return np.stack([c * x - s * y + boxes[:, 0:1], s * x + c * y + boxes[:, 1:2]], -1)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(N, >=3) points, (M, >=7) boxes -> (M, N) bool, True where the point lies inside.

    Bounds are inclusive, as in the devkit's ``points_in_box``; ``margin`` (metres) grows the
    box on every side.
    """
    points = np.asarray(points, dtype=np.float64)[:, :3]
    boxes = np.asarray(boxes, dtype=np.float64)
    if len(boxes) == 0 or len(points) == 0:
        return np.zeros((len(boxes), len(points)), dtype=bool)
    d = points[None, :, :] - boxes[:, None, :3]  # (M, N, 3)
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    lx = c * d[..., 0] + s * d[..., 1]
    ly = -s * d[..., 0] + c * d[..., 1]
    return (
        (np.abs(lx) <= boxes[:, 3:4] / 2 + margin)
        & (np.abs(ly) <= boxes[:, 4:5] / 2 + margin)
        & (np.abs(d[..., 2]) <= boxes[:, 5:6] / 2 + margin)
    )


def count_points_in_boxes(points: np.ndarray, boxes: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(M,) int64 number of points inside each box, computed in chunks of boxes."""
    boxes = np.asarray(boxes)
    out = np.zeros(len(boxes), dtype=np.int64)
    for i in range(0, len(boxes), chunk):
        out[i : i + chunk] = points_in_boxes(points, boxes[i : i + chunk]).sum(1)
    return out


def _rows(value, name: str, M: int | None, cols: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 (M, c) array with c in ``cols``; a single row may be given flat."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and a.size in cols:
        a = a[None]
    elif a.ndim == 1 and a.size == 0:
        a = a.reshape(0, cols[0])
    if a.ndim != 2 or a.shape[1] not in cols or (M is not None and a.shape[0] != M):
        want = " or ".join(f"({'M' if M is None else M}, {c})" for c in cols)
        raise ValueError(f"nusc_to_lidar: {name} must have shape {want}, got {np.shape(value)}")
    return a


def nusc_to_lidar(
    translation: np.ndarray,
    size_wlh: np.ndarray,
    rotation: np.ndarray,
    velocity: np.ndarray | None,
    lidar2global: np.ndarray,
) -> np.ndarray:
    """Global-frame nuScenes boxes -> internal (M, 9) LiDAR-frame boxes.

    Args:
        translation: (M, 3) global centres.
        size_wlh: (M, 3) sizes as nuScenes stores them, (w, l, h).
        rotation: (M, 4) quaternions (w, x, y, z), global frame.
        velocity: (M, 2) or (M, 3) global velocities (NaN allowed), or None for zeros.
        lidar2global: (4, 4) LiDAR -> global (``ego2global @ lidar2ego``).

    Yaw is the heading projected on the LiDAR xy-plane. A 2-D global velocity is taken as
    horizontal (v_z = 0) and only the xy part of its LiDAR-frame image is kept, as mmdet3d does.
    ``lidar_to_nusc`` then assumes v_z = 0 in the LiDAR frame, so the velocity round trip is
    exact for a level LiDAR (lidar2global rotates about z only) and otherwise off by the
    component along the tilt, at most ``sin(tilt)^2 |v|`` (3e-4 |v| for a 1 degree tilt).
    """
    translation = _rows(translation, "translation", None, (3,))
    M = len(translation)
    size_wlh = _rows(size_wlh, "size_wlh", M, (3,))
    rotation = _rows(rotation, "rotation", M, (4,))
    g2l = np.linalg.inv(np.asarray(lidar2global, dtype=np.float64))
    R_g2l = g2l[:3, :3]
    centre = translation @ R_g2l.T + g2l[:3, 3]
    R_box = np.einsum("ij,mjk->mik", R_g2l, quat_to_matrix(rotation)) if M else np.zeros((0, 3, 3))
    yaw = matrix_to_yaw(R_box)
    if velocity is None:
        vel = np.zeros((M, 2))
    else:
        v = _rows(velocity, "velocity", M, (2, 3))
        v3 = np.concatenate([v[:, :2], np.zeros((M, 1))], 1) if v.shape[1] == 2 else v
        vel = (v3 @ R_g2l.T)[:, :2]
    out = np.concatenate(
        [centre, size_wlh[:, [1, 0, 2]], yaw[:, None], vel],
        axis=1,
    )
    return out.astype(np.float64)


def lidar_to_nusc(boxes: np.ndarray, lidar2global: np.ndarray) -> dict[str, np.ndarray]:
    """Internal (M, 9) LiDAR-frame boxes -> nuScenes global-frame fields.

    Returns a dict with ``translation`` (M, 3), ``size`` (M, 3) as (w, l, h), ``rotation``
    (M, 4) quaternions (w, x, y, z) and ``velocity`` (M, 2) global xy velocity.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    L2G = np.asarray(lidar2global, dtype=np.float64)
    R = L2G[:3, :3]
    translation = boxes[:, :3] @ R.T + L2G[:3, 3]
    R_box = np.einsum("ij,mjk->mik", R, rotation_z(boxes[:, 6]))
    rotation = matrix_to_quat(R_box)
    v3 = np.concatenate([boxes[:, 7:9], np.zeros((len(boxes), 1))], 1)
    velocity = (v3 @ R.T)[:, :2]
    return {
        "translation": translation,
        "size": boxes[:, [4, 3, 5]].copy(),
        "rotation": rotation,
        "velocity": velocity,
    }


def transform_boxes(boxes: np.ndarray, T: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Apply a (4, 4) similarity transform (rotation about z, uniform scale, translation,
    optional mirror in y) to (M, 9) boxes: centres, sizes, yaw and velocity stay consistent.

    The transform must be of the form ``[[s R_z(a) F, t], [0, 1]]`` where ``F`` is identity or
    ``diag(1, -1, 1)`` / ``diag(-1, 1, 1)``; this is what LiDAR augmentation produces. Any other
    linear part (a tilt, a non-uniform scale, a shear) would turn a box into something that is
    not a yaw-only box, and raises ``ValueError``; ``tol`` is the relative tolerance of that check.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(
            f"transform_boxes needs a finite (4, 4) transform, got shape {T.shape}: {T.tolist()}"
        )
    A = T[:3, :3]
    scale = float(np.cbrt(abs(np.linalg.det(A))))
    expected_z = np.array([0.0, 0.0, scale])
    if (
        scale <= 0
        or not np.allclose(A[:2, :2] @ A[:2, :2].T, scale**2 * np.eye(2), atol=tol * scale**2)
        or not np.allclose(A[2], expected_z, atol=tol * scale)
        or not np.allclose(A[:2, 2], 0.0, atol=tol * scale)
        or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    ):
        raise ValueError(
            "transform_boxes needs [[s R_z(a) F, t], [0, 0, 0, 1]] (rotation about z, uniform scale, "
            f"optional x or y mirror), got {T.tolist()}; boxes cannot follow a tilt or a non-uniform scale"
        )
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ A.T + T[:3, 3]
    out[:, 3:6] = boxes[:, 3:6] * scale
    # Heading: transform the unit heading vector; velocity: linear part only.
    head = np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), np.zeros(len(boxes))], 1) @ A.T
    out[:, 6] = np.arctan2(head[:, 1], head[:, 0])
    v3 = np.concatenate([boxes[:, 7:9], np.zeros((len(boxes), 1))], 1) @ A.T
    out[:, 7:9] = v3[:, :2]
    return out


def aligned_iou_3d(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """3-D IoU of boxes that share centre and orientation, from their (..., 3) sizes.

    This is what the nuScenes scale error uses (``1 - scale_iou``): translation and rotation
    are ignored, so IoU = prod(min(a, b)) / (prod(a) + prod(b) - prod(min(a, b))). Any
    consistent size order works ((w, l, h) or (l, w, h)). Sizes must be positive.
    """
    a = np.asarray(size_a, dtype=np.float64)
    b = np.asarray(size_b, dtype=np.float64)
    if np.any(a <= 0) or np.any(b <= 0):
        raise ValueError("aligned_iou_3d needs positive sizes")
    inter = np.prod(np.minimum(a, b), axis=-1)
    return inter / (np.prod(a, axis=-1) + np.prod(b, axis=-1) - inter)
