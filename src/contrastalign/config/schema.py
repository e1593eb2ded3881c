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

from contrastalign.config.builds import default_of
from contrastalign.config.eval import EvalConfig
from contrastalign.models.camera.lss import LSSTransform
from contrastalign.models.fusion.contrastalign import ContrastAlignFusion

__all__ = ["Config", "GridConfig", "ImageConfig", "register_configs"]


@dataclass
class GridConfig:
    """The shared BEV grid and LSS depth bins; every part interpolates these.

    The defaults are ``LSSTransform``'s (BEVFusion's nuScenes values, with their sources there).
    ``xbound``/``ybound`` here are the *output* BEV grid (after any downsampling).
    """

    xbound: list[float] = field(default_factory=lambda: default_of(LSSTransform, "xbound"))
    ybound: list[float] = field(default_factory=lambda: default_of(LSSTransform, "ybound"))
    zbound: list[float] = field(default_factory=lambda: default_of(LSSTransform, "zbound"))
    dbound: list[float] = field(default_factory=lambda: default_of(LSSTransform, "dbound"))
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
    align: Any = None
    noise: Any = None
    trainer: Any = None
    logger: Any = None
    grid: GridConfig = field(default_factory=GridConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    # ContrastAlign's knobs (Eq. 7's tau, Eq. 9's K, the InfoNCE temperature): the fusion YAMLs
    # interpolate them; their defaults and sources are ContrastAlignFusion's.
    tau: float = default_of(ContrastAlignFusion, "tau")
    k: int = default_of(ContrastAlignFusion, "k")
    temperature: float = default_of(ContrastAlignFusion, "temperature")
    seed: int = 0
    device: str = "auto"


def register_configs() -> None:
    """Register the schema of the top-level config and of every group option, and the resolvers
    of ``conf/config.yaml`` (idempotent)."""
    from contrastalign.config.resolvers import register_resolvers

    register_resolvers()
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    # Every module of this package that defines ``register(cs)`` registers its group schemas.
    import contrastalign.config as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        module = importlib.import_module(f"{pkg.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if callable(register):
            register(cs)
