"""``SyntheticSource``: the synthetic world as a ``SampleSource`` (``data/source.py``).

Sample ``i`` of a split is keyframe ``i % frames_per_scene`` of scene ``i // frames_per_scene``.
Everything is deterministic in ``(seed, split, index)``: the scene from ``(seed, split,
scene)``, the sensor noise from ``(seed, split, index)``. ``lagged`` re-renders one modality
at ``t - lag_s`` (objects and the ego moved; the points are in the LiDAR frame *at that time*,
as the sensor captured them) and keeps the keyframe's boxes, labels, ``num_lidar_pts`` and
calibration, and its ``timestamp``/``cam_timestamps``: the model is told nothing, which is the
corruption (as in the nuScenes reader). A lagged camera records the truth in
``true_cam_lag_s`` (the model never reads it).

Every sample carries the ego's own motion (``ego_times`` / ``ego_poses``: the scene's
closed-form ego poses at 20 Hz over ``[t - max_lag_s, t]``, ``SyntheticWorld.ego_track``).
Like a lagged camera's ``counterparts`` and ``true_cam_lag_s``, these are computed after the
cache, never stored in it, so cache files stay valid (no ``GENERATOR_VERSION`` bump).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from contrastalign.config.world import WorldConfig
from contrastalign.data.sample import Sample
from contrastalign.data.source import Modality
from contrastalign.data.synthetic.cache import SampleCache
from contrastalign.data.synthetic.scene import Scene
from contrastalign.data.synthetic.seeding import stable_hash
from contrastalign.data.synthetic.world import FrameRender, SyntheticWorld

__all__ = ["SyntheticSource", "GENERATOR_VERSION"]

# Bump whenever a change to the generator changes its output: it invalidates every cache.
GENERATOR_VERSION = "1"
SPLITS = ("train", "val")
_SCENE_LRU = 4


def _field(cfg: Any, name: str) -> Any:
    if isinstance(cfg, Mapping | DictConfig):
        if name not in cfg:
            raise ValueError(f"data config lacks '{name}'; pass a SyntheticDataConfig-shaped config")
        return cfg[name]
    if not hasattr(cfg, name):
        raise ValueError(f"data config lacks '{name}'; pass a SyntheticDataConfig-shaped config")
    return getattr(cfg, name)


def _as_int(value: Any, name: str) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"data.{name} must be an integer, got {value!r}; compose the config (which resolves "
            "interpolations such as ${{image.height}}) or set it explicitly"
        ) from None


def _world_config(world: Any) -> WorldConfig:
    if isinstance(world, WorldConfig):
        return world
    try:
        merged = OmegaConf.merge(OmegaConf.structured(WorldConfig), world)
        return OmegaConf.to_object(merged)
    except Exception as e:  # OmegaConf raises several types for a key or type error
        raise ValueError(f"data.world is not a valid WorldConfig: {e}") from e


class SyntheticSource:
    """The embedded synthetic world, one split.

    Args:
        cfg: a ``SyntheticDataConfig``-shaped object (dataclass, OmegaConf node or mapping);
            reads ``seed, num_train, num_val, image_height, image_width, cache_dir, world``.
        split: ``"train"`` or ``"val"``.
    """

    def __init__(self, cfg: Any, split: str) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.split = split
        self.seed = _as_int(_field(cfg, "seed"), "seed")
        n = _as_int(_field(cfg, "num_train" if split == "train" else "num_val"), f"num_{split}")
        if n < 0:
            raise ValueError(f"data.num_{split} must be >= 0, got {n}")
        self.num_samples = n
        H, W = (
            _as_int(_field(cfg, "image_height"), "image_height"),
            _as_int(_field(cfg, "image_width"), "image_width"),
        )
        if H <= 0 or W <= 0:
            raise ValueError(f"data.image_height / image_width must be positive, got {H} x {W}")
        self.world_cfg = _world_config(_field(cfg, "world"))
        self.world = SyntheticWorld(self.world_cfg, (H, W))
        self.fingerprint = stable_hash(
            GENERATOR_VERSION,
            self.world.rig.fingerprint,
            H,
            W,
            self.seed,
            json.dumps(asdict(self.world_cfg), sort_keys=True),
        )
        cache_dir = _field(cfg, "cache_dir")
        self.cache = SampleCache(cache_dir, self.fingerprint) if cache_dir else None
        self._scenes: OrderedDict[int, Scene] = OrderedDict()

    def __len__(self) -> int:
        return self.num_samples

    def __repr__(self) -> str:
        return f"SyntheticSource(split={self.split!r}, n={len(self)}, seed={self.seed}, image={self.world.height}x{self.world.width})"

    # ------------------------------------------------------------------ indexing
    def _check(self, index: int) -> int:
        i = int(index)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"sample {index} out of range for the {self.split} split of {len(self)} samples")
        return i

    def locate(self, index: int) -> tuple[int, int]:
        """(scene index, keyframe index) of sample ``index``."""
        return divmod(self._check(index), self.world_cfg.frames_per_scene)

    def scene_of(self, index: int) -> Scene:
        s, _ = self.locate(index)
        if s in self._scenes:
            self._scenes.move_to_end(s)
            return self._scenes[s]
        scene = self.world.scene(self.seed, self.split, s)
        self._scenes[s] = scene
        if len(self._scenes) > _SCENE_LRU:
            self._scenes.popitem(last=False)
        return scene

    def _noise_key(self, index: int, lag_us: int) -> tuple:
        if lag_us == 0:
            return ("sample", self.seed, self.split, index)
        return ("lagged", self.seed, self.split, index, lag_us)

    # ------------------------------------------------------------------ SampleSource
    def __getitem__(self, index: int) -> Sample:
        i = self._check(index)
        return self._keyframe(i).replace(**self._ego_motion(i))

    def _ego_motion(self, i: int) -> dict[str, np.ndarray]:
        """``ego_times`` / ``ego_poses`` of sample ``i`` (computed, not cached)."""
        _, frame = self.locate(i)
        times, poses = self.world.ego_track(self.scene_of(i), frame)
        return {"ego_times": times, "ego_poses": poses}

    def _keyframe(self, i: int) -> Sample:
        """Sample ``i`` as rendered and cached: without the fields computed after the cache."""

        def make() -> Sample:
            _, frame = self.locate(i)
            sample, _ = self.world.sample(
                self.scene_of(i), frame, self._noise_key(i, 0), SyntheticWorld.token(self.seed, self.split, i)
            )
            return sample

        if self.cache is None:
            return make()
        return self.cache.get_or_create(self.cache.path(self.split, i, "key"), make)

    def _lag_us(self, lag_s: float) -> int:
        lag = float(lag_s)
        if not math.isfinite(lag) or lag < 0:
            raise ValueError(f"lag_s must be a finite number >= 0, got {lag_s!r}")
        if lag > self.world_cfg.max_lag_s + 1e-9:
            raise ValueError(
                f"lag_s={lag} exceeds data.world.max_lag_s={self.world_cfg.max_lag_s}, the span over which "
                "scenes are collision-free; raise data.world.max_lag_s"
            )
        return int(round(lag * 1e6))

    def lagged(self, index: int, lag_s: float, modality: Modality) -> Sample:
        """Keyframe ``index`` with ``modality`` ("camera" or "lidar") captured ``lag_s`` seconds
        earlier; boxes, labels, ``num_lidar_pts``, calibration, timestamps and the ego poses are
        the keyframe's. A lagged camera sets ``true_cam_lag_s`` (all six: the lag rendered, to
        the µs) and ``counterparts``; ``lag_s = 0`` is ``self[index]``."""
        if modality not in ("camera", "lidar"):
            raise ValueError(f"modality must be 'camera' or 'lidar', got {modality!r}")
        i = self._check(index)
        lag_us = self._lag_us(lag_s)
        if lag_us == 0:
            return self[i]
        # What is cached is the render; the fields computed after the cache are added below.
        base = self._keyframe(i)

        def make() -> Sample:
            scene = self.scene_of(i)
            _, frame = self.locate(i)
            t = scene.keyframe_time(frame) - lag_us * 1e-6
            fr = self.world.render(
                scene, t, self._noise_key(i, lag_us), lidar=modality == "lidar", cameras=modality == "camera"
            )
            if modality == "lidar":
                return base.replace(points=fr.lidar.points)
            return base.replace(images=fr.cameras.images)

        if self.cache is None:
            out = make()
        else:
            out = self.cache.get_or_create(self.cache.path(self.split, i, f"lag-{modality}-{lag_us}"), make)
        # Computed, not cached: cache files written before these fields existed stay valid.
        extra = self._ego_motion(i)
        if modality == "camera":
            extra["counterparts"] = self.lagged_centres(i, lag_s, base.instance_ids)
            extra["true_cam_lag_s"] = np.full(len(base.cam_names), lag_us / 1e6)
        return out.replace(**extra)

    def lagged_centres(self, index: int, lag_s: float, instance_ids: np.ndarray | None = None) -> np.ndarray:
        """(M, 3) where the GT objects of sample ``index`` stood ``lag_s`` seconds earlier, in
        the LiDAR frame *at that time*: what images captured then show, lifted as if they were
        the keyframe's (the camera counterparts of a lagged camera). ``instance_ids``: the
        sample's, if at hand (else it is loaded)."""
        i = self._check(index)
        scene = self.scene_of(i)
        _, frame = self.locate(i)
        t = scene.keyframe_time(frame) - self._lag_us(lag_s) * 1e-6
        lidar2global = scene.ego2global(t) @ self.world.rig.lidar2ego
        row = {int(v): j for j, v in enumerate(scene.instance_ids)}
        ids = self[i].instance_ids if instance_ids is None else instance_ids
        world = scene.boxes_world(t)[[row[int(v)] for v in ids]]
        g2l = np.linalg.inv(lidar2global)
        return world[:, :3] @ g2l[:3, :3].T + g2l[:3, 3]

    # ------------------------------------------------------------------ lower level
    def render_frame(
        self, index: int, lag_s: float = 0.0, lidar: bool = True, cameras: bool = True
    ) -> FrameRender:
        """The render behind sample ``index`` (or its lagged version): LiDAR hit primitives,
        the cameras' object-id and depth buffers. With ``lag_s = 0`` it matches ``self[index]``
        exactly (same noise draws)."""
        i = self._check(index)
        lag_us = self._lag_us(lag_s)
        scene = self.scene_of(i)
        _, frame = self.locate(i)
        t = scene.keyframe_time(frame) - lag_us * 1e-6
        return self.world.render(scene, t, self._noise_key(i, lag_us), lidar=lidar, cameras=cameras)
