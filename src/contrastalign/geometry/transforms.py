"""Rigid transforms, projection and quaternion helpers.

Conventions (used everywhere in the project):
- A rigid transform is a (4, 4) homogeneous matrix ``T_a2b`` that maps points in frame ``a``
  to frame ``b``: ``p_b = T_a2b @ [p_a, 1]``.
- Quaternions are ``(w, x, y, z)``, as in nuScenes and pyquaternion.
- Yaw is the rotation about +z, 0 along +x, counter-clockwise positive.
- Camera frames are OpenCV: x right, y down, z forward. ``K`` is (3, 3).

Functions take NumPy arrays. Shapes broadcast over leading dimensions where stated.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "make_transform",
    "invert_rigid",
    "transform_points",
    "rotation_z",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_to_yaw",
    "yaw_to_quat",
    "matrix_to_yaw",
    "project_to_image",
    "check_invertible",
    "so3_exp",
    "so3_log",
]


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4) homogeneous transform (float64)."""
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = np.asarray(rotation, dtype=np.float64)
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (..., 4, 4) transform, using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points -> (N, 3), in the points' dtype."""
    points = np.asarray(points)
    T = np.asarray(T, dtype=np.float64)
    out = points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return out.astype(points.dtype if np.issubdtype(points.dtype, np.floating) else np.float64)


def rotation_z(yaw: float | np.ndarray) -> np.ndarray:
    """Rotation about +z: scalar -> (3, 3); (N,) -> (N, 3, 3)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    R = np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)
    return R


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) as (w, x, y, z) -> rotation (..., 3, 3). Normalises first."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) -> unit quaternion (..., 4) (w, x, y, z) with w >= 0.

    Shepperd's method, vectorised: of the four algebraically equal formulas, each row uses the
    one built on the largest of ``4w^2, 4x^2, 4y^2, 4z^2``, which never divides by a small number.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_quat needs (..., 3, 3) rotations, got shape {R.shape}")
    m = {(i, j): R[..., i, j] for i in range(3) for j in range(3)}
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # Row k is 4 q_k * (w, x, y, z) for k = w, x, y, z.
    cand = np.stack(
        [
            np.stack([1 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]], -1),
            np.stack(
                [m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]], -1
            ),
            np.stack(
                [m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]], -1
            ),
            np.stack(
                [m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2]], -1
            ),
        ],
        -2,
    )  # (..., 4, 4)
    diag = np.diagonal(cand, axis1=-2, axis2=-1)  # (..., 4): 4 q_k^2
    best = np.argmax(diag, axis=-1)[..., None, None]
    q = np.take_along_axis(cand, best, axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_yaw(R: np.ndarray) -> np.ndarray:
    """Yaw of the rotated x-axis projected on the xy-plane: (..., 3, 3) -> (...)."""
    R = np.asarray(R, dtype=np.float64)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Quaternion (..., 4) -> yaw (...), as the devkit's ``quaternion_yaw`` (x-axis heading)."""
    return matrix_to_yaw(quat_to_matrix(q))


def yaw_to_quat(yaw: float | np.ndarray) -> np.ndarray:
    """Yaw about +z -> quaternion (..., 4) (w, x, y, z)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], -1)


def project_to_image(
    points_cam: np.ndarray, K: np.ndarray, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of (N, 3) camera-frame points.

    Returns ``(uv, depth)``: (N, 2) pixel coordinates ``u = fx x / z + cx`` (right) and
    ``v = fy y / z + cy`` (down), the convention of OpenCV and the nuScenes devkit (whatever
    ``K`` encodes, e.g. a skew, is applied as is), and (N,) depth z. Points with z <= eps
    (behind or on the image plane) get uv = nan.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    z = points_cam[:, 2]
    p = points_cam @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = p[:, :2] / z[:, None]
    uv[z <= eps] = np.nan
    return uv, z


def check_invertible(M: np.ndarray, what: str, tol: float = 1e-9) -> None:
    """Raise ``ValueError`` naming ``what`` if a square matrix is singular or not finite."""
    M = np.asarray(M, dtype=np.float64)
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{what} has non-finite entries: {M.tolist()}")
    det = float(np.linalg.det(M))
    scale = float(np.abs(M).max()) ** M.shape[-1] if M.size else 1.0
    if abs(det) <= tol * max(scale, 1e-300):
        raise ValueError(f"{what} is not invertible (det={det:.3g}); check the calibration it came from")


# Below this angle (rad) the series forms of exp/log are used (no division by ~0).
_SMALL_ANGLE = 1e-6


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3) (axis · angle, angle in [0, π]).

    Through the unit quaternion (Shepperd's method, ``geometry.transforms.matrix_to_quat``),
    which stays accurate near 0 and near π, unlike the trace formula."""
    q = matrix_to_quat(R)  # (..., 4) (w, x, y, z), w >= 0
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    # angle = 2 atan2(|v|, w); rotvec = v / |v| * angle, whose limit at |v| -> 0 is 2 v / w.
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(n > 0.5 * _SMALL_ANGLE, 2.0 * np.arctan2(n, w) / n, 2.0 / w)
    return v * factor[..., None]


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) -> rotation matrices (..., 3, 3) (Rodrigues)."""
    w = np.asarray(rotvec, dtype=np.float64)
    th2 = np.sum(w * w, axis=-1)
    th = np.sqrt(th2)
    small = th < _SMALL_ANGLE
    th_safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(th_safe) / th_safe)
    # (1 - cos θ) / θ² written as 2 sin²(θ/2) / θ², which keeps its precision at small θ.
    b = np.where(small, 0.5 - th2 / 24.0, 0.5 * (np.sin(0.5 * th_safe) / (0.5 * th_safe)) ** 2)
    K = np.zeros((*w.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)
