"""Schemas of the ``fusion/`` group: concat (BEVFusion), lidar_only, camera_only.

GraphBEV and ContrastAlign add their own options. Each fusion class declares the top-level
knobs it reads (``KNOBS``); the CLIs warn when an override sets a knob the fusion ignores.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from contrastalign.config.choices import InstanceConv, LossForm, Oracle


@dataclass
class ConcatFusionConfig:
    _target_: str = "contrastalign.models.fusion.concat.ConcatFusion"
    out_channels: int = 256  # BEVFusion ConvFuser output
    # Training-time dropout of the camera BEV into the fuser, per sample (0 = BEVFusion).
    camera_dropout: float = 0.0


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
    register_instances(cs)


@dataclass
class ContrastAlignFusionConfig:
    """ContrastAlign (paper Sec. 4.2-4.3); every default's source is in conf/fusion/contrastalign.yaml."""

    _target_: str = "contrastalign.models.fusion.contrastalign.ContrastAlignFusion"
    out_channels: int = 256
    xbound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    ybound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    tau: float = 0.1
    k: int = 8
    temperature: float = 0.1
    loss_weight: float = 0.1
    loss_form: LossForm = LossForm.infonce
    match_threshold: float = 0.3
    num_proposals: int = 200
    peak_kernel: int = 5
    proposal_channels: int = 64
    proposal_stride: int = 1
    embed_dim: int = 128
    embed_hidden: int = 256
    instance_channels: int = 64
    instance_loss_weight: float = 1.0
    gt_rois: bool = True
    gt_roi_jitter: list[float] = field(default_factory=lambda: [0.3, 0.05, 0.05])
    splat_sigma_scale: float = 0.5
    splat_radius_cells: int = 4
    viz_score_threshold: float = 0.1
    instance_conv: InstanceConv = InstanceConv.sparse
    oracle: Oracle = Oracle.none
    oracle_radius: float = 2.0
    camera_dropout: float = 0.0


@dataclass
class ContrastAlignLocalFusionConfig:
    """ContrastAlign-local (docs/methods.md); every default's source is in conf/fusion/contrastalign_local.yaml."""

    _target_: str = "contrastalign.models.fusion.contrastalign_local.ContrastAlignLocalFusion"
    out_channels: int = 256
    xbound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    ybound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    temperature: float = 0.1
    loss_weight: float = 0.1
    search_radius: float = 8.0
    offset_step: float = 1.6
    score_threshold: float = 0.1
    null_candidate: bool = True
    label_sigma: float = 0.8
    gt_anchors: bool = True
    assign_radius: float = 2.0
    detach_attention: bool = True
    heatmap_features: bool = False
    num_proposals: int = 200
    peak_kernel: int = 5
    proposal_channels: int = 64
    proposal_stride: int = 1
    embed_dim: int = 128
    embed_hidden: int = 256
    instance_channels: int = 64
    instance_loss_weight: float = 1.0
    splat_sigma_scale: float = 0.5
    splat_radius_cells: int = 4
    viz_score_threshold: float = 0.1
    instance_conv: InstanceConv = InstanceConv.sparse
    oracle: Oracle = Oracle.none
    camera_dropout: float = 0.0


@dataclass
class InstancesOnlyFusionConfig:
    _target_: str = "contrastalign.models.fusion.contrastalign.InstancesOnlyFusion"
    out_channels: int = 256
    xbound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    ybound: list[float] = field(default_factory=lambda: [-54.0, 54.0, 0.6])
    num_proposals: int = 200
    peak_kernel: int = 5
    proposal_channels: int = 64
    proposal_stride: int = 1
    instance_channels: int = 64
    instance_loss_weight: float = 1.0
    splat_sigma_scale: float = 0.5
    splat_radius_cells: int = 4
    instance_conv: InstanceConv = InstanceConv.sparse
    camera_dropout: float = 0.0


def register_instances(cs: ConfigStore) -> None:
    cs.store(group="fusion", name="contrastalign_schema", node=ContrastAlignFusionConfig)
    cs.store(group="fusion", name="instances_only_schema", node=InstancesOnlyFusionConfig)
    cs.store(group="fusion", name="contrastalign_local_schema", node=ContrastAlignLocalFusionConfig)
