"""Schema of the ``lidar/`` group (``pillars``), generated from ``PillarEncoder``'s constructor
(``models/lidar/encoders.py``)."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.lidar.encoders import PillarEncoder

PillarsConfig = builds(PillarEncoder, name="PillarsConfig")


def register(cs: ConfigStore) -> None:
    cs.store(group="lidar", name="pillars_schema", node=PillarsConfig)
