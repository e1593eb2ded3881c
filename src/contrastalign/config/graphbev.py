"""Schemas of GraphBEV (Song et al., ECCV 2024): LocalAlign as ``view_transform=graph_lss`` and
GlobalAlign + ConvFuser as ``fusion=graphbev``.

``fusion=graphbev`` selects ``view_transform=graph_lss`` in its defaults list; the ablations are
``fusion.global_align=false`` (GlobalAlign off: ConvFuser on the un-warped camera BEV) and
``view_transform=depth_lss`` (LocalAlign off: BEVFusion's DepthLSS). See docs/methods.md, "GraphBEV".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from contrastalign.config.camera import LSSConfig
from contrastalign.config.choices import KnnBackend


@dataclass
class GraphLSSConfig(LSSConfig):
    """``models/camera/graph_depth.py:GraphDepthLSSTransform`` (GraphBEV LocalAlign).

    The depth branch sees ``1 + k`` channels: the point's own depth and its ``k`` nearest
    projected neighbours' depths, each group through its own 1x1 conv (the paper's dual depth
    encoding) before BEVFusion's strided ``dtransform`` convs.
    """

    _target_: str = "contrastalign.models.camera.graph_depth.GraphDepthLSSTransform"
    # K nearest projected LiDAR neighbours in the image plane: the top-level knob ``k``
    # (GraphBEV's released bevfusion_graph config: K_graph = 8).
    k: int = "${k}"  # type: ignore[assignment]
    # Width of each 1x1 conv of the dual encoding (GraphBEV: 1 -> 8 and K -> 8, concatenated to
    # 16), then the strided convs (BEVFusion: -> 32, -> 64).
    dtransform_channels: list[int] = field(default_factory=lambda: [8, 32, 64])
    # Width of depthnet's two 3x3 convs; null = the image feature channels (BEVFusion).
    depthnet_channels: int | None = None
    # Neighbour search: auto (scipy cKDTree for CPU tensors, chunked brute force on GPU) |
    # kdtree | brute. All give the same neighbours (ties broken by point index).
    knn_backend: KnnBackend = KnnBackend.auto


@dataclass
class GraphBEVFusionConfig:
    """``models/fusion/graphbev.py:GraphBEVFusion``: GlobalAlign, then BEVFusion's ConvFuser."""

    _target_: str = "contrastalign.models.fusion.graphbev.GraphBEVFusion"
    out_channels: int = 256  # BEVFusion ConvFuser output
    # false: no GlobalAlign (ConvFuser on cat(camera BEV, LiDAR BEV), as fusion=concat).
    global_align: bool = True
    # Hidden width of the offset net (not given by the paper).
    offset_channels: int = 64
    # Training-time global shift of the camera BEV, uniform in [-max, max] cells per axis
    # (continuous, applied with grid_sample). Not given by the paper; GraphBEV's released code
    # rolls the camera BEV by 0..5 whole cells.
    max_shift_cells: float = 3.0
    # Training-time dropout of the camera BEV into the fuser (0 = GraphBEV; see concat's).
    camera_dropout: float = 0.0
    # Weight of loss_global_align, the L1 between the predicted offset and the known shift
    # (the paper gives none; its released code defines an MSE loss that it never calls).
    align_loss_weight: float = 1.0


def register(cs: ConfigStore) -> None:
    cs.store(group="view_transform", name="graph_lss_schema", node=GraphLSSConfig)
    cs.store(group="fusion", name="graphbev_schema", node=GraphBEVFusionConfig)
