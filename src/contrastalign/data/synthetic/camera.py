"""The 6 cameras: ray-cast RGB images with the same geometry the LiDAR sees.

One ray per pixel: pixel (row v, col u) looks through image point (u, v) of the scaled
nuScenes intrinsics (integer coordinates are pixel centres, as in OpenCV). Shading is
Lambertian: by day a sun (random direction per scene) plus sky ambient; by night a dim
ambient plus the ego's own lights, falling off with distance (so distant objects fade
into the dark). The ground is textured (asphalt, markings, paving, grass), the sky is a
gradient, distance haze blends into the horizon, and each camera gets an exposure gain and
Gaussian sensor noise (stronger at night). No shadows. Alongside the image the renderer
keeps an object-id buffer (instance id per pixel, -1 for none) and a z-depth buffer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contrastalign.config.world import WorldConfig
from contrastalign.data.synthetic.materials import pattern_weight
from contrastalign.data.synthetic.primitives import Primitives
from contrastalign.data.synthetic.raycast import GROUND, MISS, camera_rects, cast, hit_geometry
from contrastalign.data.synthetic.rig import Rig
from contrastalign.data.synthetic.road import Road
from contrastalign.geometry.transforms import invert_rigid

__all__ = ["CameraModel", "CameraRender"]

_DAY_AMBIENT, _SUN = 0.45, 0.75
_NIGHT_LIGHT = 1.4
_HAZE_M = {False: 500.0, True: 250.0}
_SKY = {
    False: (np.array([0.80, 0.85, 0.92], np.float32), np.array([0.38, 0.56, 0.85], np.float32)),
    True: (np.array([0.05, 0.055, 0.08], np.float32), np.array([0.005, 0.005, 0.015], np.float32)),
}


@dataclass
class CameraRender:
    """Images and per-pixel buffers of the 6 cameras (``classes.CAMERAS`` order).

    Attributes:
        images: (6, H, W, 3) uint8 RGB.
        instance: (6, H, W) int32 instance id of the labelled object seen, -1 for none.
        prim: (6, H, W) int32 primitive index seen, -1 ground, -2 sky.
        depth: (6, H, W) float32 z-depth in the camera frame (m), ``inf`` for sky.
    """

    images: np.ndarray
    instance: np.ndarray
    prim: np.ndarray
    depth: np.ndarray


class CameraModel:
    def __init__(self, rig: Rig, height: int, width: int, cfg: WorldConfig) -> None:
        self.cfg = cfg
        self.height, self.width = int(height), int(width)
        self.K = rig.intrinsics(self.height, self.width)
        self.cam2lidar = rig.cam2lidar
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
        dirs = np.einsum("cij,nj->cni", np.linalg.inv(self.K), pix)
        self.dirs_cam = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)  # (6, H*W, 3)

    def render(
        self,
        prims: Primitives,
        road: Road,
        lidar2world: np.ndarray,
        night: bool,
        sun: np.ndarray,
        rng: np.random.Generator,
    ) -> CameraRender:
        H, W = self.height, self.width
        n_cam = len(self.K)
        images = np.empty((n_cam, H, W, 3), dtype=np.uint8)
        instance = np.empty((n_cam, H, W), dtype=np.int32)
        prim_buf = np.empty((n_cam, H, W), dtype=np.int32)
        depth_buf = np.empty((n_cam, H, W), dtype=np.float32)
        noise_std = self.cfg.image_noise_night if night else self.cfg.image_noise_day
        for c in range(n_cam):
            cam2world = lidar2world @ self.cam2lidar[c]
            origin = cam2world[:3, 3].copy()
            # einsum, not @: BLAS would spread this (N, 3) x (3, 3) product over threads.
            dirs = np.einsum("nj,ij->ni", self.dirs_cam[c], cam2world[:3, :3])
            rects = camera_rects(prims, invert_rigid(cam2world), self.K[c], H, W)
            t, hit = cast(prims, origin, dirs, W, rects)
            colour = self._shade(prims, road, origin, dirs, t, hit, night, sun)
            gain = rng.uniform(0.92, 1.08)
            noise = rng.standard_normal((H * W, 3), dtype=np.float32) * np.float32(noise_std)
            img = colour * np.float32(255.0 * gain) + noise
            images[c] = np.clip(img, 0, 255).astype(np.uint8).reshape(H, W, 3)
            inst = (
                np.where(hit >= 0, prims.instance[np.maximum(hit, 0)], -1)
                if len(prims)
                else np.full(len(hit), -1)
            )
            instance[c] = inst.reshape(H, W)
            prim_buf[c] = hit.reshape(H, W)
            depth_buf[c] = (t * self.dirs_cam[c][:, 2]).reshape(H, W)
        return CameraRender(images, instance, prim_buf, depth_buf)

    def _shade(
        self,
        prims: Primitives,
        road: Road,
        origin: np.ndarray,
        dirs: np.ndarray,
        t: np.ndarray,
        hit: np.ndarray,
        night: bool,
        sun: np.ndarray,
    ) -> np.ndarray:
        """(R, 3) float32 colour in [0, ~1] per ray (display RGB, before exposure and noise)."""
        R = len(dirs)
        colour = np.zeros((R, 3), dtype=np.float32)
        normal = np.zeros((R, 3), dtype=np.float32)
        g = np.flatnonzero(hit == GROUND)
        if len(g):
            gp = origin[None, :2] + t[g, None] * dirs[g, :2]
            colour[g] = road.appearance(gp)[0]
            normal[g, 2] = 1.0
        o = np.flatnonzero(hit >= 0)
        if len(o):
            idx = hit[o]
            geo = hit_geometry(prims, idx, origin, dirs[o], t[o])
            w = pattern_weight(
                prims.pattern[idx],
                geo.point_local,
                geo.normal_local,
                prims.half[idx],
                prims.period[idx],
                geo.point,
            )
            a = prims.colour_a[idx]
            colour[o] = a + w[:, None] * (prims.colour_b[idx] - a)
            normal[o] = geo.normal
        t32 = t.astype(np.float32)  # inf for the sky
        nz = normal[:, 2]
        if night:
            facing = np.maximum(-np.einsum("ij,ij->i", normal, dirs.astype(np.float32)), 0)
            light = np.float32(self.cfg.night_ambient) * (0.8 + 0.2 * nz)
            light += (
                np.float32(_NIGHT_LIGHT)
                * facing
                / (1 + np.square(t32 / np.float32(self.cfg.night_light_range_m)))
            )
        else:
            light = np.float32(_DAY_AMBIENT) * (0.8 + 0.2 * nz) + np.float32(_SUN) * np.maximum(
                np.einsum("nj,j->n", normal, sun.astype(np.float32)), 0
            )
        horizon, zenith = _SKY[night]
        # Distance haze blends surfaces into the horizon colour (the sky has t = inf: all haze).
        haze = 1 - np.exp(-t32 / np.float32(_HAZE_M[night]))
        colour *= (light * (1 - haze))[:, None]
        colour += haze[:, None] * horizon
        sky = np.flatnonzero(hit == MISS)
        if len(sky):
            up = np.sqrt(np.clip(dirs[sky, 2], 0, 1)).astype(np.float32)[:, None]
            colour[sky] = horizon * (1 - up) + zenith * up
        return colour
