"""Continuous-time motion: constant turn rate and velocity (CTRV), in closed form.

Every mover of the world (the ego, vehicles following a curved lane, walking pedestrians)
is a CTRV track: state ``(x0, y0, yaw0, v, omega)`` at t = 0 in the world frame (z up, yaw
about +z). A vehicle on a lane of curvature k moves with ``omega = v k``, so it stays on the
lane exactly. Static objects have ``v = omega = 0``. Because the pose is a closed-form
function of t, any timestamp can be rendered and a temporal lag is exact.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ctrv_pose", "ctrv_velocity"]

_EPS_OMEGA = 1e-9


def ctrv_pose(state: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 5) states ``(x0, y0, yaw0, v, omega)`` at time ``t`` (s) -> x, y, yaw, each (n,)."""
    state = np.asarray(state, dtype=np.float64).reshape(-1, 5)
    x0, y0, th0, v, w = state.T
    th = th0 + w * t
    turning = np.abs(w) > _EPS_OMEGA
    w_safe = np.where(turning, w, 1.0)
    dx = np.where(turning, v / w_safe * (np.sin(th) - np.sin(th0)), v * t * np.cos(th0))
    dy = np.where(turning, -v / w_safe * (np.cos(th) - np.cos(th0)), v * t * np.sin(th0))
    return x0 + dx, y0 + dy, th


def ctrv_velocity(state: np.ndarray, t: float) -> np.ndarray:
    """(n, 5) states -> (n, 2) world-frame velocity (m/s) at time ``t``: speed along the heading."""
    state = np.asarray(state, dtype=np.float64).reshape(-1, 5)
    th = state[:, 2] + state[:, 4] * t
    return state[:, 3:4] * np.stack([np.cos(th), np.sin(th)], 1)
