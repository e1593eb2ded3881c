"""Schemas of the ``data/`` group: ``synthetic`` and ``nuscenes``."""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from contrastalign.config.world import WorldConfig


@dataclass
class AugmentConfig:
    """Training-time augmentation (BEVFusion / the paper's recipe as defaults).

    Image: resize factor range, crop, flip, rotation in degrees, tracked in post_rot/post_trans.
    LiDAR: global rotation (rad), scale, flip, translation std (m), tracked in lidar_aug.
    """

    enabled: bool = True
    # Image. ``resize_lim`` is relative to the size that fits the model input; BEVFusion's
    # absolute [0.38, 0.55] on 900x1600 nuScenes equals about [0.79, 1.15] of the 0.48 fit.
    resize_lim: list[float] = field(default_factory=lambda: [0.94, 1.11])
    bot_pct_lim: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rot_lim_deg: list[float] = field(default_factory=lambda: [-5.4, 5.4])
    image_flip: bool = True
    # LiDAR (BEVFusion: rotation +-pi/4, scale [0.9, 1.1], translation std 0.5, random flips).
    rot_range: list[float] = field(default_factory=lambda: [-0.785398, 0.785398])
    scale_range: list[float] = field(default_factory=lambda: [0.9, 1.1])
    translation_std: float = 0.5
    flip_x: bool = True
    flip_y: bool = True


@dataclass
class SyntheticDataConfig:
    """The embedded synthetic world. A sample is fixed by (seed, split, index)."""

    name: str = "synthetic"
    seed: int = 0
    num_train: int = 256
    num_val: int = 64
    # Rendered image size; the model input size is ``image`` (top level).
    image_height: int = "${image.height}"  # type: ignore[assignment]
    image_width: int = "${image.width}"  # type: ignore[assignment]
    cache_dir: str | None = None
    world: WorldConfig = field(default_factory=WorldConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # Zero-fill a camera image that fails to load/render (and flag it) instead of raising.
    zero_fill_missing_images: bool = False
    num_workers: int = 1


@dataclass
class NuScenesDataConfig:
    """A nuScenes dataset in the raw layout (v1.0 JSON tables + samples/, optionally sweeps/)."""

    name: str = "nuscenes"
    root: str = MISSING
    version: str = "v1.0-trainval"
    # Scene names for each split; null = every scene in the version (e.g. for a mini subset).
    train_scenes: list[str] | None = None
    val_scenes: list[str] | None = None
    # LiDAR sweeps accumulated into each sample (BEVFusion uses 9 + the keyframe); 0 = keyframe only.
    num_sweeps: int = 0
    image_height: int = "${image.height}"  # type: ignore[assignment]
    image_width: int = "${image.width}"  # type: ignore[assignment]
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    zero_fill_missing_images: bool = False
    num_workers: int = 4


def register(cs: ConfigStore) -> None:
    cs.store(group="data", name="synthetic_schema", node=SyntheticDataConfig)
    cs.store(group="data", name="nuscenes_schema", node=NuScenesDataConfig)
