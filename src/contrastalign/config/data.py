"""Schemas of the ``data/`` group (``synthetic``, ``nuscenes``) and of ``data.augment``, shared by both.

The synthetic world's knobs (``data.world``) are in ``config/world.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from contrastalign.config.choices import MisalignMode
from contrastalign.config.world import WorldConfig


@dataclass
class AugmentConfig:
    """Training-time augmentation (BEVFusion / the paper's recipe as defaults).

    Image: resize factor range, crop, flip, rotation in degrees, tracked in post_rot/post_trans.
    LiDAR: global rotation (rad), scale, flip, translation std (m), tracked in lidar_aug.
    """

    enabled: bool = True
    # Image. Resize factors are relative to the width-fit scale (model width / source width).
    # BEVFusion on 900x1600 nuScenes -> 256x704 (fit 0.44): train [0.38, 0.55] = [0.864, 1.25]
    # relative, test 0.48 = 1.09 relative (conf/data/nuscenes.yaml sets those). The synthetic
    # world renders at the model size, so its test resize is 1.0 and the range is narrower.
    resize_lim: list[float] = field(default_factory=lambda: [0.94, 1.11])
    test_resize: float = 1.0
    bot_pct_lim: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rot_lim_deg: list[float] = field(default_factory=lambda: [-5.4, 5.4])
    image_flip: bool = True
    # LiDAR (BEVFusion: rotation +-pi/4, scale [0.9, 1.1], translation std 0.5, random flips).
    rot_range: list[float] = field(default_factory=lambda: [-0.785398, 0.785398])
    scale_range: list[float] = field(default_factory=lambda: [0.9, 1.1])
    translation_std: float = 0.5
    flip_x: bool = True
    flip_y: bool = True
    # Training-time misalignment: a robustness lever, off by default (the paper and the benchmark
    # train on clean data). With probability ``misalign_prob`` a sample's cam2lidar gets a random
    # rigid error of uniform magnitude in [0, misalign_rot_deg] degrees and [0, misalign_trans_m]
    # metres (random directions, one draw shared by the 6 cameras); with probability ``lag_prob``
    # its camera images come from up to ``lag_max_s`` seconds earlier. GT stays the keyframe's.
    # misalign_mode=graphbev_code instead draws the graphbev_code evaluation preset's noise
    # (Gaussian on the 9 rotation entries and the translation, one draw for the 6 cameras) with
    # its stds scaled by a per-sample factor uniform in [0, misalign_scale_max], so that the
    # magnitude spans zero to the evaluation's (data/misalign.py:RandomMisalign).
    misalign_prob: float = 0.0
    misalign_mode: MisalignMode = MisalignMode.rigid  # rigid | graphbev_code
    misalign_rot_deg: float = 0.0
    misalign_trans_m: float = 0.0
    misalign_scale_max: float = 1.0
    lag_prob: float = 0.0
    lag_max_s: float = 0.0


@dataclass
class SyntheticDataConfig:
    """The embedded synthetic world. A sample is fixed by (seed, split, index)."""

    name: str = "synthetic"
    seed: int = 0
    num_train: int = 256
    num_val: int = 64
    # Rendered image size; the model input size is ``image`` (top level).
    image_height: int = MISSING  # the YAML interpolates ${image.height}
    image_width: int = MISSING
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
    # The version folder under root (v1.0-trainval, v1.0-mini, ...); "auto" = the only one there.
    version: str = "auto"
    # Scene names for each split. null: v1.0-trainval uses the devkit's official train/val
    # lists (data/nuscenes_splits.json); any other version (e.g. a mini subset) uses every scene.
    train_scenes: list[str] | None = None
    val_scenes: list[str] | None = None
    # LiDAR sweeps accumulated into each sample (BEVFusion uses 9 + the keyframe); 0 = keyframe only.
    num_sweeps: int = 0
    # Sweep points with |x| and |y| < this (sweep sensor frame, m) are the ego vehicle itself
    # (mmdet3d LoadPointsFromMultiSweeps(remove_close=True), radius 1.0).
    sweep_remove_close_m: float = 1.0
    # nuscenes-devkit NuScenes.box_velocity(max_time_diff=1.5): one-sided differences up to
    # this many seconds, centred ones up to twice it; NaN beyond.
    velocity_max_time_diff_s: float = 1.5
    # Temporal lag: the frame used must lie within this of t - lag (s). nuScenes cameras run
    # at 12 Hz and the LiDAR at 20 Hz, so with sweeps the nearest frame is always within
    # 0.042 s; 0.05 s only refuses data that lacks them.
    lag_tolerance_s: float = 0.05
    image_height: int = MISSING  # the YAML interpolates ${image.height}
    image_width: int = MISSING
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    zero_fill_missing_images: bool = False
    num_workers: int = 4


def register(cs: ConfigStore) -> None:
    cs.store(group="data", name="synthetic_schema", node=SyntheticDataConfig)
    cs.store(group="data", name="nuscenes_schema", node=NuScenesDataConfig)
