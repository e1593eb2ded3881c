"""What the told calibration's own structure says about its error, before any image is read.

A real camera-to-LiDAR calibration is rigid: its rotation block is orthonormal with
determinant +1. The misalignment benchmark's ``entries`` mode (Dong et al. 2023, and the
GraphBEV / ContrastAlign evaluation code, ``data/misalign.py``) adds Gaussian noise to the nine
entries of that block, so the told block ``R + E`` is not a rotation, and the error is partly
visible in the told matrix alone:

- **one error shared by the six cameras** (``graphbev_code``): ``R_c + E`` for every camera c.
  The nine entries of ``E`` are then fixed by the 36 conditions ``(R_c + E - E)^T (...) = I``:
  ``fit_shared_entries`` solves them (Gauss-Newton from E = 0), and the rotation is recovered
  exactly; only the translation is left to the images;
- **one error per camera** (``dong2023``): six conditions per camera for nine unknowns. The
  nearest rotation (polar decomposition) removes the symmetric part of the error; a small
  rotation is left, with the translation, to the images.

``classify_told`` says which of the three cases a told calibration is (``rigid`` when every
block is a rotation to within ``tol``: then the structure says nothing and the images decide).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["nearest_rotation", "orthonormality_error", "fit_shared_entries", "classify_told", "ToldStructure"]

# Float32 storage of a rigid calibration (a collated Batch) leaves |R^T R - I| ~ 1e-7.
DEFAULT_TOL = 1e-5


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation (..., 3, 3) nearest to each matrix M (..., 3, 3) in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.where(d == 0, 1.0, d)
    return (U * D[..., None, :]) @ Vt


def orthonormality_error(R: np.ndarray) -> np.ndarray:
    """(...,) max |R^T R - I| of each block (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    return np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))


_TRIU = np.triu_indices(3)


def _residuals(E: np.ndarray, Rs: np.ndarray) -> np.ndarray:
    Q = Rs - E
    return (np.swapaxes(Q, -1, -2) @ Q - np.eye(3))[:, _TRIU[0], _TRIU[1]].reshape(-1)


def fit_shared_entries(Rs: np.ndarray, iters: int = 30) -> tuple[np.ndarray, float]:
    """The additive error ``E`` (3, 3) shared by told rotation blocks ``Rs`` (C, 3, 3) such that
    every ``Rs[c] - E`` is a rotation: Gauss-Newton on the 6C conditions from E = 0.

    Returns ``(E, residual)``, the residual being the largest remaining |Q^T Q - I| (about 1e-7
    for float32 input when the shared model holds; large when it does not)."""
    Rs = np.asarray(Rs, dtype=np.float64)
    e = np.zeros(9)
    h = 1e-7
    for _ in range(iters):
        r = _residuals(e.reshape(3, 3), Rs)
        J = np.empty((len(r), 9))
        for k in range(9):
            d = np.zeros(9)
            d[k] = h
            J[:, k] = (_residuals((e + d).reshape(3, 3), Rs) - r) / h
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        e = e + step
        if np.abs(step).max() < 1e-12:
            break
    E = e.reshape(3, 3)
    Q = Rs - E
    res = float(orthonormality_error(Q).max())
    if np.any(np.linalg.det(Q) <= 0):
        res = float("inf")  # a reflection solves the conditions too; not a calibration
    return E, res


@dataclass(frozen=True)
class ToldStructure:
    """What the told rotation blocks say: ``kind`` is ``rigid`` (all rotations), ``shared_entries``
    (one additive error E for every camera, recovered) or ``entries`` (per-camera errors);
    ``rotations`` (C, 3, 3) is the structural estimate of the true rotations (the told blocks,
    ``R_c - E``, or the nearest rotations); ``residual`` the orthonormality left."""

    kind: str
    rotations: np.ndarray
    shared_error: np.ndarray | None
    residual: float


def classify_told(cam2lidar: np.ndarray, tol: float = DEFAULT_TOL) -> ToldStructure:
    """Read the told calibration (C, 4, 4): see the module docstring."""
    Rs = np.asarray(cam2lidar, dtype=np.float64)[:, :3, :3]
    err = orthonormality_error(Rs)
    if float(err.max()) <= tol and np.all(np.linalg.det(Rs) > 0):
        return ToldStructure("rigid", Rs.copy(), None, float(err.max()))
    if len(Rs) >= 2:
        E, res = fit_shared_entries(Rs)
        if res <= tol:
            return ToldStructure("shared_entries", Rs - E, E, res)
    R = nearest_rotation(Rs)
    return ToldStructure("entries", R, None, float(err.max()))
