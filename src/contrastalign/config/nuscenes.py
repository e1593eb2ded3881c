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
