"""Schemas of the ``fusion/`` group: concat (BEVFusion), lidar_only, camera_only.

GraphBEV and ContrastAlign add their own options. Each fusion class declares the top-level
knobs it reads (``KNOBS``); the CLIs warn when an override sets a knob the fusion ignores.
"""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore


@dataclass
class ConcatFusionConfig:
    _target_: str = "contrastalign.models.fusion.concat.ConcatFusion"
    out_channels: int = 256  # BEVFusion ConvFuser output


@dataclass
class LidarOnlyFusionConfig:
    _target_: str = "contrastalign.models.fusion.concat.LidarOnlyFusion"
    out_channels: int = 256


@dataclass
class CameraOnlyFusionConfig:
    _target_: str = "contrastalign.models.fusion.concat.CameraOnlyFusion"
    out_channels: int = 256


def register(cs: ConfigStore) -> None:
    cs.store(group="fusion", name="concat_schema", node=ConcatFusionConfig)
    cs.store(group="fusion", name="lidar_only_schema", node=LidarOnlyFusionConfig)
    cs.store(group="fusion", name="camera_only_schema", node=CameraOnlyFusionConfig)
