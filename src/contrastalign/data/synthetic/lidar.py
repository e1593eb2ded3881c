"""The spinning LiDAR: an HDL-32E-like beam pattern ray-cast against the scene.

32 rings at evenly spaced elevations (ring 0 lowest, as in nuScenes' ``.pcd.bin``) x
``lidar_azimuth_steps`` columns per revolution, with a random azimuth phase per sweep. A
sweep is a snapshot at one instant (no rolling motion within the revolution). Per return:
Gaussian range noise along the ray, dropout (base rate, plus more for distant low-reflectivity
surfaces, plus more for dark instances), and an intensity in [0, 255] from the surface's
reflectivity and the incidence angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.config.world import WorldConfig
from contrastalign.data.synthetic.materials import pattern_weight
from contrastalign.data.synthetic.primitives import Primitives
from contrastalign.data.synthetic.raycast import GROUND, cast, hit_geometry, lidar_rects
from contrastalign.data.synthetic.road import Road
from contrastalign.geometry.transforms import invert_rigid

__all__ = ["LidarModel", "LidarRender"]


@dataclass
class LidarRender:
    """One sweep. N returns, LiDAR frame at the capture time.

    Attributes:
        points: (N, 5) float32 (x, y, z, intensity, ring).
        prim: (N,) int64 index of the primitive hit (into the frame's ``Primitives``), -1 = ground.
        instance: (N,) int64 instance id of the labelled object hit, -1 for ground and clutter.
        range_true: (N,) float64 noise-free range (m); ``range_noise``: (N,) the noise added.
        ray: (N,) int64 flat ray index ``ring * steps + column``.
    """

    points: np.ndarray
    prim: np.ndarray
    instance: np.ndarray
    range_true: np.ndarray
    range_noise: np.ndarray
    ray: np.ndarray


class LidarModel:
    def __init__(self, cfg: WorldConfig) -> None:
        lo, hi = cfg.lidar_elevation_deg
        if cfg.lidar_beams < 1 or lo >= hi or cfg.lidar_azimuth_steps < 8:
            raise ValueError(
                "data.world: need lidar_beams >= 1, lidar_elevation_deg [low, high] with low < high "
                f"and lidar_azimuth_steps >= 8; got {cfg.lidar_beams}, {list(cfg.lidar_elevation_deg)}, "
                f"{cfg.lidar_azimuth_steps}"
            )
        self.cfg = cfg
        self.elevations = np.radians(np.linspace(lo, hi, cfg.lidar_beams))
        self.steps = int(cfg.lidar_azimuth_steps)

    def directions(self, phase: float) -> np.ndarray:
        """(beams * steps, 3) unit ray directions in the LiDAR frame, ring-major."""
        az = phase + 2 * np.pi * np.arange(self.steps) / self.steps
        ce, se = np.cos(self.elevations)[:, None], np.sin(self.elevations)[:, None]
        d = np.stack(
            [ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (len(se), self.steps))], -1
        )
        return d.reshape(-1, 3)

    def render(
        self, prims: Primitives, road: Road, lidar2world: np.ndarray, rng: np.random.Generator
    ) -> LidarRender:
        cfg = self.cfg
        phase = float(rng.uniform(0, 2 * np.pi / self.steps))
        dirs_l = self.directions(phase)
        R, origin = lidar2world[:3, :3], lidar2world[:3, 3].copy()
        dirs_w = np.einsum("nj,ij->ni", dirs_l, R)
        rects = lidar_rects(
            prims, invert_rigid(lidar2world), self.elevations, phase, self.steps, cfg.lidar_max_range_m
        )
        depth, hit = cast(prims, origin, dirs_w, self.steps, rects)
        rays = np.flatnonzero(np.isfinite(depth) & (depth <= cfg.lidar_max_range_m))
        t, h = depth[rays], hit[rays]
        refl = np.empty(len(rays), dtype=np.float64)
        cos_inc = np.empty(len(rays), dtype=np.float64)
        dark = np.zeros(len(rays), dtype=bool)
        g = h == GROUND
        if g.any():
            gp = origin[None, :2] + t[g, None] * dirs_w[rays[g], :2]
            refl[g] = road.reflectivity(gp)
            cos_inc[g] = np.abs(dirs_w[rays[g], 2])
        o = ~g
        if o.any():
            idx = h[o]
            geo = hit_geometry(prims, idx, origin, dirs_w[rays[o]], t[o])
            w = pattern_weight(
                prims.pattern[idx],
                geo.point_local,
                geo.normal_local,
                prims.half[idx],
                prims.period[idx],
                geo.point,
            )
            refl[o] = (1 - w) * prims.refl_a[idx] + w * prims.refl_b[idx]
            cos_inc[o] = np.abs(np.einsum("ij,ij->i", geo.normal, dirs_w[rays[o]]))
            dark[o] = prims.dark[idx]
        p_drop = (
            cfg.lidar_dropout
            + cfg.lidar_range_dropout * (t / cfg.lidar_max_range_m) ** 2 * (1 - np.clip(refl, 0, 1))
            + cfg.lidar_dark_dropout * dark
        )
        keep = rng.random(len(rays)) >= p_drop
        rays, t, h, refl, cos_inc = rays[keep], t[keep], h[keep], refl[keep], cos_inc[keep]
        noise = rng.normal(0.0, cfg.lidar_range_noise_m, len(rays))
        r = np.maximum(t + noise, 0.0)
        xyz = r[:, None] * dirs_l[rays]
        intensity = 255 * refl * (0.25 + 0.75 * cos_inc) * np.exp(rng.normal(0.0, 0.1, len(rays)))
        ring = rays // self.steps
        points = np.column_stack([xyz, np.clip(np.round(intensity), 0, 255), ring]).astype(np.float32)
        instance = np.where(h >= 0, prims.instance[np.maximum(h, 0)], -1)
        return LidarRender(points, h, instance, t, r - t, rays)
