"""Structured-config schemas (Hydra ConfigStore). Call ``register_configs()`` before composing."""

from contrastalign.config.schema import Config, GridConfig, ImageConfig, register_configs

__all__ = ["Config", "GridConfig", "ImageConfig", "register_configs"]
