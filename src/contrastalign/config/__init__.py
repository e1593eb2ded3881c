"""Structured-config schemas (Hydra ConfigStore). Call ``register_configs()`` before composing.

The schemas are imported on first use (``contrastalign.config.Config``), not with the package:
the model modules import ``config.choices``, and the generated schemas import the models.
"""

__all__ = ["Config", "GridConfig", "ImageConfig", "register_configs"]


def __getattr__(name: str):
    if name in __all__:
        from contrastalign.config import schema

        return getattr(schema, name)
    raise AttributeError(f"module 'contrastalign.config' has no attribute {name!r}")
