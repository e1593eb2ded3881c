"""The evidence an edge-based alignment scores: LiDAR edge points and image edges (NumPy).

LiDAR side (``lidar_edges``). A spinning LiDAR samples each ring densely in azimuth (0.33 deg,
about 1.6 px at the bench image size) and sparsely in elevation (2.8 deg between the bench's 16
rings). Edges are therefore taken *along* rings, between azimuth-adjacent returns of one ring:

- a **depth edge** where the range jumps (by ``max(min_jump_m, rel_jump * near range)``): the
  silhouette of the nearer surface lies between the two returns, so the edge point is placed
  on the mid-azimuth ray at the nearer range (Levinson & Thrun's depth discontinuities, with the
  half-step bias removed);
- an **intensity edge** where the range is continuous but the reflectivity steps (by
  ``max(int_min, int_rel * the larger)``), persistently (the next return on each side agrees),
  so that the 10 % intensity noise of a uniform surface does not fire: painted markings, the
  border of the road, a window in a facade. The edge point is the midpoint of the two returns.

Image side (``ImageEdges``). For each camera and blur level: the gradient of the grey image,
non-maximum suppression along the gradient, a sub-pixel position along it (parabola through
the three magnitudes), and the edges kept above ``keep`` (the strongest share of pixels) with
their unit normals. A nearest-edge table (the Euclidean distance transform's indices) answers
"which edge is (about) nearest to pixel (u, v)" in O(1). Pixel coordinates are those of the image as
given (OpenCV: integer coordinates at pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["LidarEdges", "lidar_edges", "ImageEdges", "image_edges", "grey"]

DEPTH, INTENSITY = 0, 1


@dataclass
class LidarEdges:
    """LiDAR edge points of one sweep, LiDAR frame (un-augmented). ``points`` (E, 3) float64,
    ``kind`` (E,) int8 (0 depth, 1 intensity), ``azimuth_step`` the ring sampling (rad)."""

    points: np.ndarray
    kind: np.ndarray
    azimuth_step: float

    def __len__(self) -> int:
        return len(self.points)


def _empty_edges(step: float = float("nan")) -> LidarEdges:
    return LidarEdges(np.zeros((0, 3)), np.zeros(0, np.int8), step)


def lidar_edges(
    points: np.ndarray,
    min_jump_m: float = 0.2,
    rel_jump: float = 0.05,
    int_min: float = 8.0,
    int_rel: float = 0.35,
    min_range_m: float = 1.0,
) -> LidarEdges:
    """Depth and intensity edges along the rings of one sweep.

    Args:
        points: (N, >=5) ``(x, y, z, intensity, ring, ...)`` in the LiDAR frame, one sweep
            (accumulated sweeps interleave in azimuth and break the ring neighbourhoods).
        min_jump_m, rel_jump: a depth edge needs a range jump above both ``min_jump_m`` and
            ``rel_jump`` times the nearer range.
        int_min, int_rel: an intensity edge needs a step above ``int_min`` and above
            ``int_rel`` times the larger intensity, kept by the next return on each side.
        min_range_m: returns nearer than this (the ego's own body) are ignored.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 5 or len(pts) < 4:
        return _empty_edges()
    pts = pts[np.isfinite(pts[:, :5]).all(1)]
    r = np.linalg.norm(pts[:, :3], axis=1)
    pts, r = pts[r > min_range_m], r[r > min_range_m]
    if len(pts) < 4:
        return _empty_edges()
    ring = np.round(pts[:, 4]).astype(np.int64)
    az = np.arctan2(pts[:, 1], pts[:, 0])
    order = np.lexsort((az, ring))
    p, ring, az, r, inten = pts[order, :3], ring[order], az[order], r[order], pts[order, 3]
    d = np.diff(az)
    same = ring[1:] == ring[:-1]
    positive = d[same & (d > 0)]
    if len(positive) < 3:
        return _empty_edges()
    step = float(np.median(positive))
    gap = np.round(d / step)
    adj = np.zeros(len(p), bool)  # adj[k]: k and k+1 are neighbours on one ring
    adj[:-1] = same & (gap == 1)
    i = np.flatnonzero(adj)
    j = i + 1
    ri, rj = r[i], r[j]
    near = np.minimum(ri, rj)
    jump = np.abs(ri - rj)
    depth = jump > np.maximum(min_jump_m, rel_jump * near)
    mid = p[i] / ri[:, None] + p[j] / rj[:, None]
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    depth_pts = mid[depth] * near[depth, None]
    # Intensity: a persistent step, i.e. i-1 ~ i and j ~ j+1 on their own sides.
    ok_prev = np.r_[False, adj[:-1]][i]  # i-1 and i are neighbours
    ok_next = adj[j]  # j and j+1 are neighbours
    ip, jn = np.maximum(i - 1, 0), np.minimum(j + 1, len(p) - 1)
    thr = np.maximum(int_min, int_rel * np.maximum(inten[i], inten[j]))
    sign = np.sign(inten[j] - inten[i])
    persistent = (
        ok_prev
        & ok_next
        & (sign * (inten[j] - inten[ip]) > 0.7 * thr)
        & (sign * (inten[jn] - inten[i]) > 0.7 * thr)
    )
    smooth = jump < 0.03 * near + 0.1
    intensity = ~depth & smooth & (np.abs(inten[j] - inten[i]) > thr) & persistent
    int_pts = 0.5 * (p[i] + p[j])[intensity]
    kind = np.r_[np.full(len(depth_pts), DEPTH, np.int8), np.full(len(int_pts), INTENSITY, np.int8)]
    return LidarEdges(np.concatenate([depth_pts, int_pts]), kind, step)


def grey(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) or (H, W) image, any real dtype -> (H, W) float64 grey in [0, 255] units, with
    non-finite pixels set to 0 (a NaN image is a black one)."""
    g = np.asarray(image, dtype=np.float64)
    if g.ndim == 3:
        g = g.mean(-1)
    return np.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)


# NMS neighbour offsets (dy, dx) of the gradient direction quantised to 0, 45, 90, 135 degrees.
_OFFSETS = np.array([[0, 1], [1, 1], [1, 0], [1, -1]])


@dataclass
class ImageEdges:
    """Sub-pixel edges of one image at one blur level (coordinates of the image as given).

    ``x``, ``y`` (E,) edge positions; ``nx``, ``ny`` (E,) unit normals (the gradient
    direction); ``nearest`` (h, w) int64 index of the nearest edge of each pixel of the table,
    -1 where there are none; ``cell`` the table's pixel size in image pixels (``factor``)."""

    x: np.ndarray
    y: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    nearest: np.ndarray
    cell: int

    def __len__(self) -> int:
        return len(self.x)

    def lookup(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Index of the nearest edge to each image point (u, v) (any shape), -1 outside the
        image or where the image has no edge."""
        h, w = self.nearest.shape
        c = self.cell
        x = np.floor((u + 0.5) / c).astype(np.int64)
        y = np.floor((v + 0.5) / c).astype(np.int64)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        out = np.full(np.shape(u), -1, np.int64)
        out[ok] = self.nearest[y[ok], x[ok]]
        return out


def image_edges(
    g: np.ndarray, blur: float, keep: float, factor: int = 1, min_contrast: float = 2.0
) -> ImageEdges:
    """Edges of a grey image ``g`` (H, W) at Gaussian blur ``blur`` (pixels of the image as
    given), keeping the strongest ``keep`` share of pixels, and only edges whose gradient
    magnitude exceeds ``min_contrast`` (grey levels per pixel; a black or flat image has none).
    ``factor`` > 1 works on the image area-averaged by that integer factor (for speed on large
    images); positions are still returned in the image's own pixels."""
    H, W = g.shape
    if factor > 1:
        h, w = H // factor, W // factor
        g = g[: h * factor, : w * factor].reshape(h, factor, w, factor).mean((1, 3))
        blur = blur / factor
    if blur > 0:
        g = ndimage.gaussian_filter(g, blur, mode="nearest")
    gx = ndimage.sobel(g, 1, mode="nearest") / 8.0
    gy = ndimage.sobel(g, 0, mode="nearest") / 8.0
    mag = np.hypot(gx, gy)
    ang = np.arctan2(gy, gx)
    q = (np.round(ang / (np.pi / 4)) % 4).astype(np.int64)
    h, w = mag.shape
    pad = np.pad(mag, 1)
    is_max = np.zeros((h, w), bool)
    for k, (dy, dx) in enumerate(_OFFSETS):
        a = pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]  # the neighbour along +direction
        b = pad[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        is_max |= (q == k) & (mag >= a) & (mag > b)
    n_keep = int(keep * mag.size)
    top = (
        float(np.partition(mag.ravel(), mag.size - n_keep)[mag.size - n_keep])
        if 0 < n_keep < mag.size
        else 0.0
    )
    thr = max(top, min_contrast / factor)
    edge = is_max & (mag >= thr)
    ey, ex = np.nonzero(edge)
    nearest = np.full((h, w), -1, np.int64)
    if len(ex):
        table = np.full((h, w), -1, np.int64)
        table[ey, ex] = np.arange(len(ex))
        # The chessboard transform's nearest edge is within a pixel of the Euclidean one's, at
        # half its cost; the scorer measures the exact distance to the edge it names.
        _, (iy, ix) = ndimage.distance_transform_cdt(~edge, metric="chessboard", return_indices=True)
        nearest = table[iy, ix]
    # Sub-pixel position along the gradient direction: the vertex of the parabola through the
    # magnitudes of the edge pixel and its two neighbours (computed at the edge pixels only).
    offsets = _OFFSETS[q[ey, ex]]
    dirs = offsets.astype(np.float64)
    m0 = mag[ey, ex]
    a = pad[1 + ey + offsets[:, 0], 1 + ex + offsets[:, 1]]
    b = pad[1 + ey - offsets[:, 0], 1 + ex - offsets[:, 1]]
    den = a - 2.0 * m0 + b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.where(den < 0, 0.5 * (b - a) / den, 0.0), -0.5, 0.5)
    # Centre of table pixel x is image pixel (x + 0.5) * factor - 0.5.
    x = (ex + s * dirs[:, 1] + 0.5) * factor - 0.5
    y = (ey + s * dirs[:, 0] + 0.5) * factor - 0.5
    theta = ang[ey, ex]
    return ImageEdges(x, y, np.cos(theta), np.sin(theta), nearest, int(factor))
