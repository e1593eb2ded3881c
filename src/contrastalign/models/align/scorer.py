"""How well a candidate calibration puts the LiDAR edge points on image edges (NumPy).

For camera c and a rigid correction ``theta = (w, tau)`` of its base calibration ``T_b = [R | t]``
(``params.py``), the LiDAR edge points ``p`` project at

    x = (exp(w) R)^-1 (p - t - tau),   (u, v) = (K x)[:2] / (K x)[2]

with ``K`` the pixel map of the image as the model sees it (intrinsics after the image
augmentation). Each point then looks up its nearest image edge (``features.ImageEdges``) and
scores ``sigma^2 / (sigma^2 + d^2)`` (a Geman-McClure kernel: about 1 on an edge, falling to 0
beyond a few sigma, so clutter and unmatched points cannot pull), where ``d`` is the distance to
the edge's *line* (along its normal) plus whatever lies beyond half a table cell along it: a
point may slide along an edge for free, but not off its end. The score is the sum over points.

Everything is vectorised over K candidates at once, so a grid of hundreds of candidates costs
one pass. ``R`` need not be orthonormal (a told ``entries`` calibration is scored as told).
"""

from __future__ import annotations

import numpy as np

from contrastalign.geometry.transforms import so3_exp
from contrastalign.models.align.features import ImageEdges

__all__ = ["EdgeScorer", "MIN_DEPTH_M"]

MIN_DEPTH_M = 0.5


class EdgeScorer:
    """Scores of candidate calibrations of one frame.

    Args:
        points: (P, 3) LiDAR edge points, LiDAR frame (un-augmented).
        pixel_maps: (C, 3, 3) intrinsics after image augmentation (``post_rot``/``post_trans``
            folded in: ``[u', v', 1] ~ pixel_maps[c] @ x_cam``).
        image_size: (H, W) of the images as the model sees them.
        edges: ``edges[level][c]``: the ``ImageEdges`` of camera c at each blur level, or None
            for a camera without a usable image.
    """

    def __init__(
        self,
        points: np.ndarray,
        pixel_maps: np.ndarray,
        image_size: tuple[int, int],
        edges: list[list[ImageEdges | None]],
    ) -> None:
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.K = np.asarray(pixel_maps, dtype=np.float64)
        self.H, self.W = (int(v) for v in image_size)
        self.edges = edges
        self.num_cameras = len(self.K)

    def project(self, c: int, A: np.ndarray, t: np.ndarray, points: np.ndarray | None = None):
        """Points through ``x = A_k (p - t_k)`` for K candidates (``A`` (K, 3, 3), ``t`` (K, 3))
        -> u, v, z each (K, P); ``points`` (P, 3) defaults to all edge points. The pixel map's
        third row is taken as the depth row (true of intrinsics and of affine augmentation)."""
        pts = self.points if points is None else points
        KA = self.K[c] @ A  # (K, 3, 3): camera and pixel map in one
        w = KA @ pts.T - (KA @ t[..., None])  # (K, 3, P)
        z = w[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = w[:, 0] / z
            v = w[:, 1] / z
        return u, v, z

    def candidates_view(self, c: int, base: np.ndarray, widen: float = 1.0) -> np.ndarray:
        """The edge points camera c can see under calibrations near ``base`` (4, 4): in front of
        it and within the image widened by ``widen`` image sizes on every side (so the scoring
        of K candidates skips the points behind and far beside the camera)."""
        T = np.asarray(base, dtype=np.float64)[None]
        u, v, z = self.project(c, np.linalg.inv(T[:, :3, :3]), T[:, :3, 3])
        m = (z[0] > MIN_DEPTH_M) & (np.abs(u[0] - self.W / 2) < (0.5 + widen) * self.W)
        m &= np.abs(v[0] - self.H / 2) < (0.5 + widen) * self.H
        return self.points[m]

    def _kernel(self, c: int, u: np.ndarray, v: np.ndarray, z: np.ndarray, level: int, sigma: float):
        """(K, P) kernel values and the in-view mask of projected points."""
        em = self.edges[level][c]
        inside = (z > MIN_DEPTH_M) & (u >= -0.5) & (u < self.W - 0.5) & (v >= -0.5) & (v < self.H - 0.5)
        if em is None or len(em) == 0:
            return np.zeros(u.shape), inside
        uu, vv = np.where(inside, u, 0.0), np.where(inside, v, 0.0)
        idx = em.lookup(uu, vv)
        good = inside & (idx >= 0)
        idx = np.where(good, idx, 0)
        du, dv = uu - em.x[idx], vv - em.y[idx]
        nx, ny = em.nx[idx], em.ny[idx]
        along_normal = nx * du + ny * dv
        beyond_end = np.maximum(np.abs(nx * dv - ny * du) - 0.5 * em.cell, 0.0)
        d2 = along_normal**2 + beyond_end**2
        return np.where(good, sigma**2 / (sigma**2 + d2), 0.0), inside

    def score(self, c: int, base: np.ndarray, thetas: np.ndarray, level: int, sigma: float) -> np.ndarray:
        """(K,) scores of camera c at corrections ``thetas`` (K, 6) of ``base`` (4, 4)."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
        if self.edges[level][c] is None:
            return np.zeros(len(thetas))
        R, t = base[:3, :3], base[:3, 3]
        pts = self.candidates_view(c, base)
        A = np.linalg.inv(so3_exp(thetas[:, :3]) @ R)
        u, v, z = self.project(c, A, t[None] + thetas[:, 3:6], pts)
        k, _ = self._kernel(c, u, v, z, level, sigma)
        return k.sum(1)

    def score_matrices(self, c: int, T: np.ndarray, level: int, sigma: float) -> np.ndarray:
        """(K,) scores of camera c at calibrations ``T`` (K, 4, 4) (any 3x3 block)."""
        T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
        u, v, z = self.project(c, np.linalg.inv(T[:, :3, :3]), T[:, :3, 3])
        k, _ = self._kernel(c, u, v, z, level, sigma)
        return k.sum(1)

    def matches(self, c: int, T: np.ndarray, level: int, radius: float = 1.0) -> tuple[int, int]:
        """(in view, within ``radius`` px of an edge's line) counts of camera c at ``T`` (4, 4)."""
        T = np.asarray(T, dtype=np.float64)[None]
        u, v, z = self.project(c, np.linalg.inv(T[:, :3, :3]), T[:, :3, 3])
        # sigma -> 0 limit: a point "matches" when its kernel at sigma = radius is >= 1/2.
        k, inside = self._kernel(c, u, v, z, level, radius)
        return int(inside.sum()), int((k >= 0.5).sum())
