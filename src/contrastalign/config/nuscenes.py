"""Schema of ``data=nuscenes`` (the raw-layout reader, ``data/nuscenes.py``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING

from contrastalign.config.augment import AugmentConfig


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
    image_height: int = "${image.height}"  # type: ignore[assignment]
    image_width: int = "${image.width}"  # type: ignore[assignment]
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    zero_fill_missing_images: bool = False
    num_workers: int = 4
