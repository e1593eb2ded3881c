"""The world's shapes: upright primitives with exact ray intersection, in the world frame.

Every object and piece of clutter is a union of primitives that stand upright (rotated only
about +z), which keeps intersection cheap and exact:

- ``BOX``: a cuboid, ``half = (hx, hy, hz)`` half-extents along its local x (yaw), y, z;
- ``CYLINDER``: a vertical cylinder, ``half = (r, r, hz)``;
- ``CONE``: a vertical truncated cone, radius ``half[0]`` at the bottom (z = -hz) and
  ``top_radius`` at the top (z = +hz), ``half = (r_bottom, r_bottom, hz)``;
- ``SPHERE``: ``half = (r, r, r)``.

``centre`` is the centre of the primitive's bounding box, so ``centre``/``yaw``/``half``
describe a bounding box for every kind (used for culling). The ground plane z = 0 is not a
primitive; the ray caster handles it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "BOX",
    "CYLINDER",
    "CONE",
    "SPHERE",
    "KIND_NAMES",
    "Primitives",
    "intersect",
    "intersect_trig",
    "surface_normal_local",
]

BOX, CYLINDER, CONE, SPHERE = 0, 1, 2, 3
KIND_NAMES = ("box", "cylinder", "cone", "sphere")
_T_EPS = 1e-4  # hits closer than this to the ray origin are ignored (self-intersection guard)


@dataclass
class Primitives:
    """A structure of arrays over m primitives (world frame unless stated otherwise).

    Attributes:
        kind: (m,) int8, one of BOX, CYLINDER, CONE, SPHERE.
        centre: (m, 3) float64 bounding-box centre.
        yaw: (m,) float64 rotation about +z.
        half: (m, 3) float64 bounding half-extents (see the module docstring per kind).
        top_radius: (m,) float64 top radius of cones (0 for other kinds).
        instance: (m,) int64 instance id of the labelled object it belongs to, -1 for clutter.
        owner: (m,) int64 index of the owning object in its scene, -1 for clutter.
        colour_a, colour_b: (m, 3) float32 display RGB in [0, 1].
        pattern: (m,) int8 pattern id (``materials.py``) choosing between a and b.
        period: (m,) float32 pattern period (m).
        refl_a, refl_b: (m,) float32 LiDAR reflectivity of the a and b parts, in [0, 1].
        dark: (m,) bool, a dark finish (extra LiDAR dropout).
    """

    kind: np.ndarray
    centre: np.ndarray
    yaw: np.ndarray
    half: np.ndarray
    top_radius: np.ndarray
    instance: np.ndarray
    owner: np.ndarray
    colour_a: np.ndarray
    colour_b: np.ndarray
    pattern: np.ndarray
    period: np.ndarray
    refl_a: np.ndarray
    refl_b: np.ndarray
    dark: np.ndarray

    def __len__(self) -> int:
        return int(len(self.kind))

    def take(self, idx: np.ndarray) -> Primitives:
        return Primitives(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def replace(self, **changes: np.ndarray) -> Primitives:
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        data.update(changes)
        return Primitives(**data)

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Primitives.empty()
        return Primitives(
            **{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Primitives)}
        )

    @staticmethod
    def empty() -> Primitives:
        z = np.zeros(0)
        return Primitives(
            kind=np.zeros(0, np.int8),
            centre=np.zeros((0, 3)),
            yaw=z,
            half=np.zeros((0, 3)),
            top_radius=z,
            instance=np.zeros(0, np.int64),
            owner=np.zeros(0, np.int64),
            colour_a=np.zeros((0, 3), np.float32),
            colour_b=np.zeros((0, 3), np.float32),
            pattern=np.zeros(0, np.int8),
            period=np.zeros(0, np.float32),
            refl_a=np.zeros(0, np.float32),
            refl_b=np.zeros(0, np.float32),
            dark=np.zeros(0, bool),
        )

    def corners(self) -> np.ndarray:
        """(m, 8, 3) corners of each primitive's bounding box, world frame."""
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        local = signs[None] * self.half[:, None, :]
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = c * local[..., 0] - s * local[..., 1]
        y = s * local[..., 0] + c * local[..., 1]
        return np.stack([x, y, local[..., 2]], -1) + self.centre[:, None, :]

    def to_local(self, idx: np.ndarray, points: np.ndarray) -> np.ndarray:
        """World (K, 3) points -> the frames of primitives ``idx`` (K,)."""
        rel = points - self.centre[idx]
        c, s = np.cos(self.yaw[idx]), np.sin(self.yaw[idx])
        return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)

    def normal_to_world(self, idx: np.ndarray, n_local: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw[idx]), np.sin(self.yaw[idx])
        return np.stack(
            [c * n_local[:, 0] - s * n_local[:, 1], s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], 1
        )


def _local_rays(
    origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, cos_yaw: np.ndarray, sin_yaw: np.ndarray
):
    """Ray origins and directions in the primitives' frames, as six (F,) component arrays."""
    rx, ry, rz = origin[0] - centre[:, 0], origin[1] - centre[:, 1], origin[2] - centre[:, 2]
    dx, dy = dirs[:, 0], dirs[:, 1]
    c, s = cos_yaw, sin_yaw
    return c * rx + s * ry, c * ry - s * rx, rz, c * dx + s * dy, c * dy - s * dx, dirs[:, 2]


def _slab(lo, ld, h):
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / ld
        t1 = (-h - lo) * inv
        t2 = (h - lo) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _box(ox, oy, oz, dx, dy, dz, half):
    # A ray lying exactly in a slab plane gives NaN, which counts as a miss.
    a0, b0 = _slab(ox, dx, half[:, 0])
    a1, b1 = _slab(oy, dy, half[:, 1])
    a2, b2 = _slab(oz, dz, half[:, 2])
    tmin = np.maximum(np.maximum(a0, a1), a2)
    tmax = np.minimum(np.minimum(b0, b1), b2)
    return np.where((tmax >= tmin) & (tmin > _T_EPS), tmin, np.inf)


def _caps(ox, oy, oz, dx, dy, dz, hz, r_bottom, r_top):
    best = np.full(len(ox), np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for z, r in ((hz, r_top), (-hz, r_bottom)):
            t = (z - oz) / dz
            x = ox + t * dx
            y = oy + t * dy
            ok = (t > _T_EPS) & (x * x + y * y <= r * r)
            best = np.where(ok & (t < best), t, best)
    return best


def _cylinder(ox, oy, oz, dx, dy, dz, half):
    r, hz = half[:, 0], half[:, 2]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - r * r
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    z = oz + t * dz
    side = np.where((disc >= 0) & (a > 0) & (t > _T_EPS) & (np.abs(z) <= hz), t, np.inf)
    return np.minimum(side, _caps(ox, oy, oz, dx, dy, dz, hz, r, r))


def _cone(ox, oy, oz, dx, dy, dz, half, top):
    r0, hz = half[:, 0], half[:, 2]
    k = (top - r0) / (2 * hz)  # radius grows by k per metre of height
    Q = r0 + k * hz + k * oz  # radius at the ray origin's height
    Kd = k * dz
    a = dx * dx + dy * dy - Kd * Kd
    b = 2 * (ox * dx + oy * dy - Q * Kd)
    c = ox * ox + oy * oy - Q * Q
    disc = b * b - 4 * a * c
    sq = np.sqrt(np.maximum(disc, 0))
    best = np.full(len(ox), np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for sign in (-1.0, 1.0):
            t = (-b + sign * sq) / (2 * a)
            z = oz + t * dz
            ok = (disc >= 0) & (np.abs(a) > 1e-12) & (t > _T_EPS) & (np.abs(z) <= hz) & (Q + Kd * t >= 0)
            best = np.where(ok & (t < best), t, best)
    return np.minimum(best, _caps(ox, oy, oz, dx, dy, dz, hz, r0, top))


def _sphere(ox, oy, oz, dx, dy, dz, half):
    r = half[:, 0]
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - r * r
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    return np.where((disc >= 0) & (t > _T_EPS), t, np.inf)


def intersect(
    kind: int,
    origin: np.ndarray,
    dirs: np.ndarray,
    centre: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    top_radius: np.ndarray,
) -> np.ndarray:
    """Ray parameter of the first hit of F rays with F primitives of one ``kind`` (pairwise).

    Args:
        origin: (3,) shared ray origin, world frame.
        dirs: (F, 3) ray directions (any length; t is in units of |dir|).
        centre, yaw, half, top_radius: (F, 3), (F,), (F, 3), (F,) parameters of the
            primitive paired with each ray.

    Returns:
        (F,) float64 ``t`` with the hit at ``origin + t dir``; ``inf`` where the ray misses.
        A ray starting inside a primitive does not hit it.
    """
    return intersect_trig(kind, origin, dirs, centre, np.cos(yaw), np.sin(yaw), half, top_radius)


def intersect_trig(kind, origin, dirs, centre, cos_yaw, sin_yaw, half, top_radius) -> np.ndarray:
    """``intersect`` with the yaw given as its cosine and sine (F,) (precomputed per primitive)."""
    rays = _local_rays(np.asarray(origin, dtype=np.float64), dirs, centre, cos_yaw, sin_yaw)
    if kind == BOX:
        return _box(*rays, half)
    if kind == CYLINDER:
        return _cylinder(*rays, half)
    if kind == CONE:
        return _cone(*rays, half, top_radius)
    if kind == SPHERE:
        return _sphere(*rays, half)
    raise ValueError(f"unknown primitive kind {kind}")


def surface_normal_local(kind: int, p: np.ndarray, half: np.ndarray, top_radius: np.ndarray) -> np.ndarray:
    """Outward unit normals (K, 3) at surface points ``p`` (K, 3) in the primitives' frames."""
    K = len(p)
    n = np.zeros((K, 3))
    if K == 0:
        return n
    if kind == BOX:
        ratio = np.abs(p) / np.maximum(half, 1e-9)
        axis = np.argmax(ratio, axis=1)
        n[np.arange(K), axis] = np.sign(p[np.arange(K), axis])
        return n
    if kind == SPHERE:
        return p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    rho = np.hypot(p[:, 0], p[:, 1])
    hz = half[:, 2]
    if kind == CYLINDER:
        r = half[:, 0]
        side = np.abs(rho - r) < np.abs(hz - np.abs(p[:, 2]))
        slope = np.zeros(K)
    elif kind == CONE:
        r0 = half[:, 0]
        slope = (top_radius - r0) / (2 * hz)
        r = r0 + slope * (p[:, 2] + hz)
        cos_side = 1 / np.sqrt(1 + slope * slope)
        side = np.abs(rho - r) * cos_side < np.abs(hz - np.abs(p[:, 2]))
    else:
        raise ValueError(f"unknown primitive kind {kind}")
    radial = np.stack([p[:, 0], p[:, 1]], 1) / np.maximum(rho, 1e-12)[:, None]
    side_n = np.concatenate([radial, -slope[:, None]], 1)
    side_n /= np.linalg.norm(side_n, axis=1, keepdims=True)
    cap_n = np.zeros((K, 3))
    cap_n[:, 2] = np.sign(p[:, 2])
    return np.where(side[:, None], side_n, cap_n)
