"""The parameterisation of a calibration correction, in NumPy.

A *rigid correction* of one camera is ``theta = (w, tau)``, six numbers: a rotation vector
``w`` (radians, axis-angle, in the LiDAR frame) and a translation ``tau`` (metres, LiDAR frame).
It acts on a told ``cam2lidar`` ``T = [R | t]`` (camera -> LiDAR) as

    apply(theta, T) = [exp(w) R | t + tau],

which is how every corruption of ``data/misalign.py`` in ``rigid`` mode perturbs ``T`` (the
rotation of the camera's axes in the LiDAR frame, and a shift of its centre). Corrections form a
group, the direct product SO(3) x R^3: ``compose(b, a)`` applies ``a`` then ``b``
(``apply(compose(b, a), T) = apply(b, apply(a, T))``) and ``invert(a)`` undoes ``a``.

``correction_between(T_from, T_to)`` is the rigid correction taking one rigid calibration to
another (used to report the told error where the truth is known).
"""

from __future__ import annotations

import numpy as np

from contrastalign.geometry.transforms import so3_exp, so3_log

__all__ = [
    "apply_correction",
    "compose",
    "invert",
    "correction_between",
]


def apply_correction(theta: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``[exp(w) R | t + tau]`` of corrections (..., 6) and calibrations (..., 4, 4) (broadcast)."""
    theta = np.asarray(theta, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    shape = np.broadcast_shapes(theta.shape[:-1], T.shape[:-2])
    out = np.broadcast_to(T, shape + (4, 4)).copy()
    out[..., :3, :3] = so3_exp(theta[..., :3]) @ out[..., :3, :3]
    out[..., :3, 3] = out[..., :3, 3] + theta[..., 3:6]
    return out


def compose(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The correction that applies ``a`` (..., 6) and then ``b`` (..., 6)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    R = so3_exp(b[..., :3]) @ so3_exp(a[..., :3])
    return np.concatenate([so3_log(R), a[..., 3:6] + b[..., 3:6]], -1)


def invert(a: np.ndarray) -> np.ndarray:
    """The correction that undoes ``a`` (..., 6)."""
    a = np.asarray(a, dtype=np.float64)
    return np.concatenate([-a[..., :3], -a[..., 3:6]], -1)


def correction_between(T_from: np.ndarray, T_to: np.ndarray) -> np.ndarray:
    """(..., 6) rigid correction ``theta`` with ``apply(theta, T_from) = T_to``, for rigid
    calibrations (..., 4, 4). A non-rigid ``T_from`` (entries noise) is first projected onto its
    nearest rotation (``structure.nearest_rotation``): what remains is reported."""
    from contrastalign.models.align.structure import nearest_rotation

    T_from = np.asarray(T_from, dtype=np.float64)
    T_to = np.asarray(T_to, dtype=np.float64)
    R_from = nearest_rotation(T_from[..., :3, :3])
    w = so3_log(T_to[..., :3, :3] @ np.swapaxes(R_from, -1, -2))
    return np.concatenate([w, T_to[..., :3, 3] - T_from[..., :3, 3]], -1)
