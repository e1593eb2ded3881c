"""Vectorised ray casting of primitives and the ground plane, shared by LiDAR and cameras.

A sensor is a grid of rays (rows x cols) from one origin: camera pixels (row = v, col = u) or
LiDAR rings x azimuth steps. Each primitive is culled to the rectangle of grid cells its
bounding box can cover (projected bounds for a camera; azimuth and elevation bounds for the
LiDAR, wrapping in azimuth), so a ray is tested only against primitives that may cover it.
The (ray, primitive) pairs ("fragments") of all primitives of one kind are intersected in a
single vectorised call; a depth buffer (``np.minimum.at``) keeps the nearest hit per ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.data.synthetic.primitives import (
    KIND_NAMES,
    Primitives,
    intersect_trig,
    surface_normal_local,
)

__all__ = [
    "GROUND",
    "MISS",
    "camera_rects",
    "lidar_rects",
    "cast",
    "HitGeometry",
    "hit_geometry",
    "ground_hits",
]

GROUND, MISS = -1, -2  # hit codes besides primitive indices
_EDGES = np.array([(i, i ^ b) for i in range(8) for b in (1, 2, 4) if not i & b])  # 12 box edges


def _to_frame(T_world2s: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T_world2s[:3, :3].T + T_world2s[:3, 3]


def camera_rects(
    prims: Primitives,
    world2cam: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    near: float = 0.05,
    margin: int = 1,
) -> np.ndarray:
    """(m, 4) int64 ``(row0, n_rows, col0, n_cols)`` of pixels each primitive may cover.

    The bounding box is clipped by the near plane (its 12 edges are cut at z = near) and the
    remaining polytope projected; pixel (row v, col u) is the ray through image point (u, v),
    integer coordinates being pixel centres (OpenCV). ``n_rows = 0`` means culled.
    """
    m = len(prims)
    out = np.zeros((m, 4), dtype=np.int64)
    if m == 0:
        return out
    P = _to_frame(world2cam, prims.corners().reshape(-1, 3)).reshape(m, 8, 3)
    a, b = P[:, _EDGES[:, 0]], P[:, _EDGES[:, 1]]  # (m, 12, 3)
    za, zb = a[..., 2], b[..., 2]
    cross = (za - near) * (zb - near) < 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        f = np.where(cross, (near - za) / (zb - za), 0.0)
    cut = a + f[..., None] * (b - a)
    pts = np.concatenate([P, cut], 1)  # (m, 20, 3)
    valid = np.concatenate([P[..., 2] >= near, cross], 1)
    z = np.where(valid, pts[..., 2], 1.0)
    uvw = pts @ K.T
    u = np.where(valid, uvw[..., 0] / z, np.nan)
    v = np.where(valid, uvw[..., 1] / z, np.nan)
    any_valid = valid.any(1)
    with np.errstate(invalid="ignore"):
        umin, umax = (
            np.nanmin(np.where(any_valid[:, None], u, 0), 1),
            np.nanmax(np.where(any_valid[:, None], u, 0), 1),
        )
        vmin, vmax = (
            np.nanmin(np.where(any_valid[:, None], v, 0), 1),
            np.nanmax(np.where(any_valid[:, None], v, 0), 1),
        )
    c0 = np.clip(np.ceil(umin) - margin, 0, width)
    c1 = np.clip(np.floor(umax) + margin, -1, width - 1)
    r0 = np.clip(np.ceil(vmin) - margin, 0, height)
    r1 = np.clip(np.floor(vmax) + margin, -1, height - 1)
    ok = any_valid & (c1 >= c0) & (r1 >= r0)
    out[:, 0] = r0
    out[:, 1] = np.where(ok, r1 - r0 + 1, 0)
    out[:, 2] = c0
    out[:, 3] = np.where(ok, c1 - c0 + 1, 0)
    return out


def lidar_rects(
    prims: Primitives,
    world2lidar: np.ndarray,
    elevations: np.ndarray,
    phase: float,
    steps: int,
    max_range: float,
    margin: int = 1,
) -> np.ndarray:
    """(m, 4) int64 ``(ring0, n_rings, col0, n_cols)`` for a spinning LiDAR.

    Column j looks along azimuth ``phase + 2 pi j / steps`` (LiDAR frame, from +x towards +y);
    ring r at ``elevations[r]`` (ascending, radians). Columns wrap: cells are
    ``(col0 + k) % steps``. Azimuth bounds are exact for the bounding box (a polytope);
    elevation bounds use its z range and horizontal distance range, which is conservative.
    """
    m = len(prims)
    out = np.zeros((m, 4), dtype=np.int64)
    if m == 0:
        return out
    P = _to_frame(world2lidar, prims.corners().reshape(-1, 3)).reshape(m, 8, 3)
    c = P.mean(1)
    rho_c = np.hypot(c[:, 0], c[:, 1])
    r_xy = np.hypot(P[..., 0] - c[:, None, 0], P[..., 1] - c[:, None, 1]).max(1)
    rho_min, rho_max = np.maximum(rho_c - r_xy, 0.0), rho_c + r_xy
    zmin, zmax = P[..., 2].min(1), P[..., 2].max(1)
    gap = np.maximum(np.maximum(zmin, -zmax), 0.0)
    in_range = np.hypot(rho_min, gap) <= max_range
    az_c = np.arctan2(c[:, 1], c[:, 0])
    rel = (np.arctan2(P[..., 1], P[..., 0]) - az_c[:, None] + np.pi) % (2 * np.pi) - np.pi
    step = 2 * np.pi / steps
    j0 = np.ceil((az_c + rel.min(1) - phase) / step).astype(np.int64) - margin
    j1 = np.floor((az_c + rel.max(1) - phase) / step).astype(np.int64) + margin
    full = rho_c <= r_xy
    n_cols = np.where(full, steps, np.minimum(j1 - j0 + 1, steps))
    col0 = np.where(full, 0, j0 % steps)
    el_max = np.arctan2(zmax, np.where(zmax > 0, rho_min, rho_max))
    el_min = np.arctan2(zmin, np.where(zmin < 0, rho_min, rho_max))
    r0 = np.clip(np.searchsorted(elevations, el_min, "left") - margin, 0, len(elevations))
    r1 = np.clip(np.searchsorted(elevations, el_max, "right") - 1 + margin, -1, len(elevations) - 1)
    ok = in_range & (r1 >= r0) & (n_cols > 0)
    out[:, 0] = r0
    out[:, 1] = np.where(ok, r1 - r0 + 1, 0)
    out[:, 2] = col0
    out[:, 3] = np.where(ok, n_cols, 0)
    return out


def _fragments(rects: np.ndarray, sel: np.ndarray, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat ray indices and primitive indices of every cell in the rectangles ``rects[sel]``."""
    r0, nr, c0, nc = rects[sel].T
    count = nr * nc
    total = int(count.sum())
    prim = np.repeat(sel, count)
    start = np.repeat(np.cumsum(count) - count, count)
    off = np.arange(total, dtype=np.int64) - start
    ncf = np.repeat(nc, count)
    row = np.repeat(r0, count) + off // ncf
    col = (np.repeat(c0, count) + off % ncf) % n_cols
    return row * n_cols + col, prim


def ground_hits(origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(R,) ray parameter of the ground plane z = 0 (world), ``inf`` for rays that do not descend."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = -origin[2] / dirs[:, 2]
    return np.where((dirs[:, 2] < 0) & (t > 0), t, np.inf)


def cast(
    prims: Primitives,
    origin: np.ndarray,
    dirs: np.ndarray,
    n_cols: int,
    rects: np.ndarray,
    ground: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of every ray.

    Args:
        prims: world-frame primitives.
        origin: (3,) world ray origin; dirs: (R, 3) world unit directions, row-major grid.
        n_cols: grid width (for the rectangles); rects: from ``camera_rects``/``lidar_rects``.
        ground: also intersect the ground plane z = 0.

    Returns:
        ``depth`` (R,) distance along each ray (``inf`` = no hit) and ``hit`` (R,) int64: the
        primitive index, ``GROUND`` or ``MISS``.
    """
    depth = ground_hits(origin, dirs) if ground else np.full(len(dirs), np.inf)
    hit = np.where(np.isfinite(depth), GROUND, MISS).astype(np.int64)
    rays, ts, owners = [], [], []
    live = (rects[:, 1] > 0) & (rects[:, 3] > 0)
    cos_yaw, sin_yaw = np.cos(prims.yaw), np.sin(prims.yaw)
    for kind in range(len(KIND_NAMES)):
        sel = np.flatnonzero(live & (prims.kind == kind))
        if len(sel) == 0:
            continue
        ray, prim = _fragments(rects, sel, n_cols)
        t = intersect_trig(
            kind,
            origin,
            dirs[ray],
            prims.centre[prim],
            cos_yaw[prim],
            sin_yaw[prim],
            prims.half[prim],
            prims.top_radius[prim],
        )
        keep = t < depth[ray]  # cheap early rejection against the ground
        rays.append(ray[keep])
        ts.append(t[keep])
        owners.append(prim[keep])
    if rays:
        ray, t, prim = np.concatenate(rays), np.concatenate(ts), np.concatenate(owners)
        np.minimum.at(depth, ray, t)
        win = t == depth[ray]
        hit[ray[win]] = prim[win]
    return depth, hit


@dataclass
class HitGeometry:
    """Surface data of K primitive hits (world frame unless named local)."""

    point: np.ndarray  # (K, 3)
    normal: np.ndarray  # (K, 3) unit, outward
    point_local: np.ndarray  # (K, 3) in the primitive's frame
    normal_local: np.ndarray  # (K, 3)


def hit_geometry(
    prims: Primitives, prim: np.ndarray, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray
) -> HitGeometry:
    """Surface point and normal of rays ``dirs`` (K, 3) hitting primitives ``prim`` (K,) at ``t``."""
    point = origin[None] + t[:, None] * dirs
    c, s = np.cos(prims.yaw)[prim], np.sin(prims.yaw)[prim]
    rel = point - prims.centre[prim]
    local = np.empty_like(rel)
    local[:, 0] = c * rel[:, 0] + s * rel[:, 1]
    local[:, 1] = c * rel[:, 1] - s * rel[:, 0]
    local[:, 2] = rel[:, 2]
    kinds = prims.kind[prim]
    n_local = np.empty_like(local)
    for kind in np.unique(kinds):
        m = kinds == kind
        idx = prim[m]
        n_local[m] = surface_normal_local(int(kind), local[m], prims.half[idx], prims.top_radius[idx])
    normal = np.empty_like(n_local)
    normal[:, 0] = c * n_local[:, 0] - s * n_local[:, 1]
    normal[:, 1] = s * n_local[:, 0] + c * n_local[:, 1]
    normal[:, 2] = n_local[:, 2]
    return HitGeometry(point, normal, local, n_local)
