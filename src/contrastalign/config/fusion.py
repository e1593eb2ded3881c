"""Schemas of the ``fusion/`` group, generated from the constructors in ``models/fusion/``:
concat (BEVFusion), lidar_only, camera_only, graphbev (GlobalAlign + ConvFuser), contrastalign,
contrastalign_local and instances_only. The channel counts come from the branches (the detector
passes them). Each fusion class declares the top-level knobs it reads (``KNOBS``); the CLIs warn
when an override sets a knob the fusion ignores."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.fusion.concat import CameraOnlyFusion, ConcatFusion, LidarOnlyFusion
from contrastalign.models.fusion.contrastalign import ContrastAlignFusion, InstancesOnlyFusion
from contrastalign.models.fusion.contrastalign_local import ContrastAlignLocalFusion
from contrastalign.models.fusion.graphbev import GraphBEVFusion

_BRANCHES = ("camera_channels", "lidar_channels")

ConcatFusionConfig = builds(ConcatFusion, exclude=_BRANCHES)
LidarOnlyFusionConfig = builds(LidarOnlyFusion, exclude=_BRANCHES)
CameraOnlyFusionConfig = builds(CameraOnlyFusion, exclude=_BRANCHES)
GraphBEVFusionConfig = builds(GraphBEVFusion, exclude=_BRANCHES)
ContrastAlignFusionConfig = builds(ContrastAlignFusion, exclude=_BRANCHES)
ContrastAlignLocalFusionConfig = builds(ContrastAlignLocalFusion, exclude=_BRANCHES)
InstancesOnlyFusionConfig = builds(InstancesOnlyFusion, exclude=_BRANCHES)

_OPTIONS = {
    "concat": ConcatFusionConfig,
    "lidar_only": LidarOnlyFusionConfig,
    "camera_only": CameraOnlyFusionConfig,
    "graphbev": GraphBEVFusionConfig,
    "contrastalign": ContrastAlignFusionConfig,
    "contrastalign_local": ContrastAlignLocalFusionConfig,
    "instances_only": InstancesOnlyFusionConfig,
}


def register(cs: ConfigStore) -> None:
    for option, schema in _OPTIONS.items():
        cs.store(group="fusion", name=f"{option}_schema", node=schema)
