"""The ego's own motion around a keyframe, as a motion of the keyframe's LiDAR frame (NumPy).

A ``Sample`` may carry ego poses at several times (``ego_times`` (T,) int64 µs, ``ego_poses``
(T, 4, 4) ego -> global; ``data/sample.py``). This module turns them into the pose, at any
absolute time t (µs), of the ego-rigid LiDAR frame expressed in the keyframe's LiDAR frame:

    M(t) = inv(ego2global @ lidar2ego) @ E(t) @ lidar2ego                       (4, 4)

so ``M(timestamp) = I`` and a point fixed to the car at ``x`` (LiDAR frame) sits, at time t,
at ``M(t) @ x`` in the keyframe LiDAR frame. Like ``cam2lidar``, M is in the *un-augmented*
LiDAR frame; the model applies ``lidar_aug`` after it. The relative poses are small numbers,
so they survive float32 (``collate`` carries them as ``Batch.lidar_motion``).

Interpolation. The knots are the LiDAR poses ``M_k = M(ego_times[k])``; between two knots the
LiDAR origin moves linearly and the rotation is slerped (``R0 @ exp(s log(R0^T R1))``). That
is E(t) interpolated with linear translation of the LiDAR mount point rather than of the ego
origin; the two differ by |lever arm| · Δθ² / 8 (0.15 mm for a 1.9 m lever turning 0.5 rad/s
at 20 Hz), and interpolating M itself is what lets the torch version
(``collate.interpolate_motion``), which only sees the M_k, agree with this one exactly.
Outside ``[ego_times[0], ego_times[-1]]`` the same formula is extrapolated, i.e. with the
constant velocity and yaw (rotation) rate of the two nearest poses. With a single pose the
motion is constant (the identity when that pose is ``ego2global``); without a trajectory
(``ego_times is None``) the only known pose is ``ego2global`` at ``timestamp``, so M = I.

A camera told ``cam2lidar`` at its own timestamp t_c whose images were really taken ``lag``
seconds earlier was at ``camera_lag_correction(...) @ cam2lidar``, with the correction
``M(t_c - lag) @ inv(M(t_c))``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from contrastalign.geometry.transforms import invert_rigid, so3_exp, so3_log

if TYPE_CHECKING:
    from contrastalign.data.sample import Sample

__all__ = [
    "so3_log",
    "so3_exp",
    "interpolate_poses",
    "knot_motions",
    "lidar_motion_arrays",
    "lidar_motion",
    "lag_correction_arrays",
    "camera_lag_correction",
]


def interpolate_poses(times: np.ndarray, poses: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Rigid poses (T, 4, 4) at ``times`` (T,) -> the poses at ``t`` (any shape) -> (*t.shape, 4, 4).

    Linear in translation, slerp in rotation, between the two knots around each t; outside the
    knots the two nearest are extrapolated (constant velocity and rotation rate). With T = 1
    the pose is constant. ``times`` must be strictly increasing, in any unit shared with ``t``
    (µs integers are exact; they are differenced before any division)."""
    times = np.asarray(times)
    poses = np.asarray(poses, dtype=np.float64)
    t = np.asarray(t)
    if times.ndim != 1 or poses.shape != (len(times), 4, 4) or len(times) == 0:
        raise ValueError(
            f"interpolate_poses needs times (T,) and poses (T, 4, 4) with T >= 1, got {times.shape} "
            f"and {poses.shape}"
        )
    if len(times) == 1:
        return np.broadcast_to(poses[0], (*t.shape, 4, 4)).copy()
    if np.any(np.diff(times) <= 0):
        raise ValueError("interpolate_poses needs strictly increasing times; sort them and drop duplicates")
    # side="right": a query exactly at knot k (k < T-1) gets s = 0 on [k, k+1], so knots are exact.
    i1 = np.clip(np.searchsorted(times, t, side="right"), 1, len(times) - 1)
    i0 = i1 - 1
    span = (times[i1] - times[i0]).astype(np.float64)
    s = (t - times[i0]).astype(np.float64) / span
    P0, P1 = poses[i0], poses[i1]
    R0 = P0[..., :3, :3]
    rel = so3_log(np.swapaxes(R0, -1, -2) @ P1[..., :3, :3])
    out = np.zeros((*np.shape(t), 4, 4))
    out[..., :3, :3] = R0 @ so3_exp(s[..., None] * rel)
    out[..., :3, 3] = P0[..., :3, 3] + s[..., None] * (P1[..., :3, 3] - P0[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def knot_motions(ego_poses: np.ndarray | None, lidar2ego: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
    """(T, 4, 4) the LiDAR motion at each carried ego pose: ``inv(ego2global @ lidar2ego) @
    ego_poses[k] @ lidar2ego``; (1, 4, 4) identity when ``ego_poses`` is None."""
    if ego_poses is None:
        return np.eye(4)[None]
    lidar2ego = np.asarray(lidar2ego, dtype=np.float64)
    g2l = invert_rigid(np.asarray(ego2global, dtype=np.float64) @ lidar2ego)
    return g2l @ np.asarray(ego_poses, dtype=np.float64) @ lidar2ego


def lidar_motion_arrays(
    ego_times: np.ndarray | None,
    ego_poses: np.ndarray | None,
    lidar2ego: np.ndarray,
    ego2global: np.ndarray,
    t_us: np.ndarray | float,
) -> np.ndarray:
    """M(t) (*t_us.shape, 4, 4): the ego-rigid LiDAR frame at absolute time ``t_us`` (µs),
    in the keyframe's (un-augmented) LiDAR frame; see the module docstring.

    Args:
        ego_times: (T,) int64 µs, strictly increasing, or None (no trajectory: M = I).
        ego_poses: (T, 4, 4) ego -> global at ``ego_times``, or None.
        lidar2ego: (4, 4) LiDAR -> ego.
        ego2global: (4, 4) the ego pose at the keyframe (LiDAR) timestamp.
        t_us: absolute times in µs, any shape (float allowed for sub-µs times).
    """
    if (ego_times is None) != (ego_poses is None):
        raise ValueError("ego_times and ego_poses must be given together (or both None)")
    t = np.asarray(t_us)
    if ego_times is None:
        return np.broadcast_to(np.eye(4), (*t.shape, 4, 4)).copy()
    return interpolate_poses(ego_times, knot_motions(ego_poses, lidar2ego, ego2global), t)


def lidar_motion(sample: Sample, t_us: np.ndarray | float) -> np.ndarray:
    """``lidar_motion_arrays`` on a ``Sample``'s fields: (*t_us.shape, 4, 4)."""
    return lidar_motion_arrays(sample.ego_times, sample.ego_poses, sample.lidar2ego, sample.ego2global, t_us)


def lag_correction_arrays(
    ego_times: np.ndarray | None,
    ego_poses: np.ndarray | None,
    lidar2ego: np.ndarray,
    ego2global: np.ndarray,
    t_cam_us: np.ndarray | float,
    lag_s: np.ndarray | float,
) -> np.ndarray:
    """(..., 4, 4) the left-multiplier ``M(t_c - lag) @ inv(M(t_c))`` that moves a camera told
    ``cam2lidar`` at its timestamp ``t_cam_us`` (µs) to where it was ``lag_s`` seconds earlier:
    ``T_eff = correction @ cam2lidar``. ``t_cam_us`` and ``lag_s`` broadcast together; a
    positive lag is an earlier capture."""
    t_c, lag = np.broadcast_arrays(
        np.asarray(t_cam_us, dtype=np.float64), np.asarray(lag_s, dtype=np.float64)
    )
    M = lidar_motion_arrays(ego_times, ego_poses, lidar2ego, ego2global, np.stack([t_c - lag * 1e6, t_c]))
    return M[0] @ invert_rigid(M[1])


def camera_lag_correction(sample: Sample, cam_index: int, lag_s: np.ndarray | float) -> np.ndarray:
    """(4, 4) (or (*lag_s.shape, 4, 4)) ``M(t_c - lag_s) @ inv(M(t_c))`` for camera ``cam_index``
    of ``sample``, t_c = ``cam_timestamps[cam_index]``: ``correction @ sample.cam2lidar[c]`` is
    where that camera was if its images were really captured ``lag_s`` seconds earlier."""
    c = int(cam_index)
    if not 0 <= c < len(sample.cam_timestamps):
        raise IndexError(f"cam_index {cam_index} out of range for {len(sample.cam_timestamps)} cameras")
    return lag_correction_arrays(
        sample.ego_times,
        sample.ego_poses,
        sample.lidar2ego,
        sample.ego2global,
        int(sample.cam_timestamps[c]),
        lag_s,
    )
