"""Schemas of the ``lidar/`` group (``pillars``) and the ``head/`` group (``transfusion``, ``centerpoint``).

Grid-derived fields (``point_cloud_range``, ``xbound``, ``ybound``) are interpolated from the
top-level ``grid`` in the YAMLs. The pillar network defaults are small (demo-sized, the anchors'
values in the comments); the heads default to the anchors' (TransFusion / CenterPoint) values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from contrastalign.config.choices import RadiusRule


@dataclass
class PillarsConfig:
    """``models.lidar_encoders.PillarEncoder``: pillars -> PFN -> canvas -> SECOND + FPN."""

    _target_: str = "contrastalign.models.lidar.encoders.PillarEncoder"
    point_cloud_range: list[float] = MISSING
    xbound: list[float] = MISSING
    ybound: list[float] = MISSING
    # (px, py) metres; null derives it from the grid cell and the backbone strides / upsampling.
    pillar_size: list[float] | None = None
    # Voxelisation limits (PointPillars nuScenes in mmdet3d: 64 points, 30k-40k pillars).
    max_points_per_pillar: int = 32
    max_pillars: int = 30000
    point_features: int = 5  # x, y, z, intensity, ring
    pfn_channels: int = 32  # PointPillars: 64
    # SECOND stages on the pillar canvas and the FPN back onto the output grid.
    backbone_channels: list[int] = field(default_factory=lambda: [32, 64])
    layer_nums: list[int] = field(default_factory=lambda: [1, 2])
    layer_strides: list[int] = field(default_factory=lambda: [2, 2])
    fpn_channels: list[int] = field(default_factory=lambda: [32, 32])
    upsample_strides: list[float] = field(default_factory=lambda: [1.0, 2.0])


@dataclass
class BEVDecoderConfig:
    """``models.bev_decoder.BEVDecoder`` on the fused BEV (BEVFusion's SECOND + SECONDFPN)."""

    out_channels: list[int] = field(default_factory=lambda: [128, 256])
    layer_nums: list[int] = field(default_factory=lambda: [5, 5])
    layer_strides: list[int] = field(default_factory=lambda: [1, 2])
    fpn_out_channels: list[int] = field(default_factory=lambda: [256, 256])
    upsample_strides: list[float] = field(default_factory=lambda: [1.0, 2.0])


@dataclass
class TransFusionHeadConfig:
    """``models.heads.transfusion.TransFusionHead``; defaults are TransFusion / BEVFusion nuScenes values."""

    _target_: str = "contrastalign.models.heads.transfusion.TransFusionHead"
    xbound: list[float] = MISSING
    ybound: list[float] = MISSING
    num_classes: int = 10
    decoder: BEVDecoderConfig | None = field(default_factory=BEVDecoderConfig)
    hidden_channels: int = 128
    num_proposals: int = 200  # ANCHORS.md: top-200 heatmap peaks
    num_heads: int = 8
    ffn_channels: int = 256
    dropout: float = 0.1
    head_channels: int = 64
    peak_kernel: int = 3  # 3x3 max-pool, 1x1 for unsuppressed_classes (ANCHORS.md)
    unsuppressed_classes: list[str] = field(default_factory=lambda: ["pedestrian", "traffic_cone"])
    # Hungarian cost (ANCHORS.md): focal x 0.15 + normalised BEV L1 x 0.25 - IoU x 0.25.
    cls_cost_weight: float = 0.15
    reg_cost_weight: float = 0.25
    iou_cost_weight: float = 0.25
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    heatmap_alpha: float = 2.0
    heatmap_gamma: float = 4.0
    # Heatmap radius: gaussian_radius(l, w, overlap=0.1), at least 2 (ANCHORS.md).
    gaussian_overlap: float = 0.1
    min_radius: int = 2
    radius_rule: RadiusRule = (
        RadiusRule.centerpoint
    )  # the anchors' formula; "exact" solves the overlap condition
    code_weights: list[float] = field(default_factory=lambda: [1.0] * 8 + [0.2, 0.2])
    loss_heatmap_weight: float = 1.0
    loss_cls_weight: float = 1.0
    loss_bbox_weight: float = 0.25
    score_threshold: float = 0.0
    max_boxes: int = 200


@dataclass
class CenterPointHeadConfig:
    """``models.heads.centerpoint.CenterPointHead``; defaults follow CenterPoint (one task group)."""

    _target_: str = "contrastalign.models.heads.centerpoint.CenterPointHead"
    xbound: list[float] = MISSING
    ybound: list[float] = MISSING
    num_classes: int = 10
    decoder: BEVDecoderConfig | None = field(default_factory=BEVDecoderConfig)
    shared_channels: int = 64
    head_channels: int = 64
    peak_kernel: int = 3
    num_peaks: int = 500  # CenterPoint test_cfg max_per_img
    score_threshold: float = 0.1  # CenterPoint test_cfg score_threshold
    max_boxes: int = 500
    gaussian_overlap: float = 0.1
    min_radius: int = 2
    radius_rule: RadiusRule = RadiusRule.centerpoint
    code_weights: list[float] = field(default_factory=lambda: [1.0] * 8 + [0.2, 0.2])
    heatmap_alpha: float = 2.0
    heatmap_gamma: float = 4.0
    loss_heatmap_weight: float = 1.0
    loss_bbox_weight: float = 0.25


def register(cs: ConfigStore) -> None:
    cs.store(group="lidar", name="pillars_schema", node=PillarsConfig)
    cs.store(group="head", name="transfusion_schema", node=TransFusionHeadConfig)
    cs.store(group="head", name="centerpoint_schema", node=CenterPointHeadConfig)
