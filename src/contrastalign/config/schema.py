"""The top-level structured-config schema, and registration of every group's schema.

Hydra checks every override against these dataclasses: an unknown key or a value of the wrong
type fails at composition, naming the key. Each group option's YAML starts with
``defaults: [<name>_schema, _self_]`` so that the option is typed by its dataclass.

Group schemas live beside this file, one module per area, each with a ``register(cs)`` that
``register_configs`` discovers.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from contrastalign.config.engine import EvalConfig

__all__ = ["Config", "GridConfig", "ImageConfig", "register_configs"]


@dataclass
class GridConfig:
    """The shared BEV grid and LSS depth bins; every module interpolates these.

    BEVFusion nuScenes values: xbound/ybound [-54, 54, 0.3] (camera BEV, downsampled 2x to
    180 x 180 at 0.6 m), zbound [-10, 10, 20], dbound [1, 60, 0.5] (D = 118).
    ``xbound``/``ybound`` here are the *output* BEV grid (after any downsampling).
    """

    xbound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    ybound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    zbound: list[float] = field(default_factory=lambda: [-10.0, 10.0, 20.0])
    dbound: list[float] = field(default_factory=lambda: [1.0, 60.0, 0.5])
    # Point-cloud range for voxelisation: [x_min, y_min, z_min, x_max, y_max, z_max].
    point_cloud_range: list[float] = field(default_factory=lambda: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0])


@dataclass
class ImageConfig:
    """Model input image size (after resize/crop). BEVFusion / the paper: 256 x 704."""

    height: int = 256
    width: int = 704


@dataclass
class Config:
    data: Any = MISSING
    # Model parts and engine groups; each option is typed by its own schema (see register()).
    backbone: Any = None
    view_transform: Any = None
    lidar: Any = None
    fusion: Any = None
    head: Any = None
    noise: Any = None
    trainer: Any = None
    logger: Any = None
    grid: GridConfig = field(default_factory=GridConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    # ContrastAlign knobs, interpolated by the fusion configs.
    tau: float = 0.1  # Eq. 7: BEV IoU threshold for positive pairs; Table 7's best (Alg. 1 says 0.2)
    k: int = 8  # Eq. 9: K nearest camera instances (negatives / retrieval candidates); Table 8's best
    temperature: float = 0.1  # InfoNCE temperature (the paper's Eq. 1 symbol, value not given)
    seed: int = 0
    device: str = "auto"


def register_configs() -> None:
    """Register the schema of the top-level config and of every group option (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    # Every module of this package that defines ``register(cs)`` registers its group schemas.
    import contrastalign.config as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        module = importlib.import_module(f"{pkg.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if callable(register):
            register(cs)
