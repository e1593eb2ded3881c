"""Schemas of the ``data/`` group: ``synthetic`` and ``nuscenes``."""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from contrastalign.config.augment import AugmentConfig
from contrastalign.config.nuscenes import NuScenesDataConfig
from contrastalign.config.world import WorldConfig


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


def register(cs: ConfigStore) -> None:
    cs.store(group="data", name="synthetic_schema", node=SyntheticDataConfig)
    cs.store(group="data", name="nuscenes_schema", node=NuScenesDataConfig)
