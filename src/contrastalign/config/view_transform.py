"""Schemas of the ``view_transform/`` group, generated from the constructors in
``models/camera/``: ``lss`` (BEVFusion LSSTransform), ``depth_lss`` (DepthLSSTransform) and
``graph_lss`` (GraphBEV's LocalAlign, which ``fusion=graphbev`` selects). ``in_channels`` comes
from the image encoder (the detector passes it)."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from contrastalign.config.builds import builds
from contrastalign.models.camera.depth_lss import DepthLSSTransform
from contrastalign.models.camera.graph_depth import GraphDepthLSSTransform
from contrastalign.models.camera.lss import LSSTransform

LSSConfig = builds(LSSTransform, name="LSSConfig", exclude=("in_channels",))
DepthLSSConfig = builds(
    DepthLSSTransform, name="DepthLSSConfig", exclude=("in_channels",), bases=(LSSConfig,)
)
GraphLSSConfig = builds(
    GraphDepthLSSTransform,
    name="GraphLSSConfig",
    exclude=("in_channels", "depth_in_channels"),  # 1 + num_neighbours, set by the class
    bases=(LSSConfig,),
)


def register(cs: ConfigStore) -> None:
    cs.store(group="view_transform", name="lss_schema", node=LSSConfig)
    cs.store(group="view_transform", name="depth_lss_schema", node=DepthLSSConfig)
    cs.store(group="view_transform", name="graph_lss_schema", node=GraphLSSConfig)
