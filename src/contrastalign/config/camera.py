"""Schemas of the camera branch: the ``backbone/`` group (image encoder) and the
``view_transform/`` group (LSS, DepthLSS). Defaults are the paper's / BEVFusion's values;
the demo preset shrinks them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from contrastalign.config.choices import Arch, BevPool


# ---------------------------------------------------------------- backbone/ (image encoder)
@dataclass
class BackboneConfig:
    """``models/camera/encoder.py:ImageEncoder``: trunk + GeneralizedLSSFPN to one stride."""

    _target_: str = "contrastalign.models.camera.encoder.ImageEncoder"
    arch: Arch = MISSING
    # BEVFusion GeneralizedLSSFPN: 256 channels at stride 8 (256 x 704 -> 32 x 88).
    out_channels: int = 256
    stride: int = 8
    # Local state dict of the trunk (torch.load(weights_only=True)); null = random init.
    pretrained: str | None = None
    # false: allow missing/unexpected keys in ``pretrained`` (with a warning).
    strict: bool = True


@dataclass
class TinyBackboneConfig(BackboneConfig):
    """A small ResNet-style CNN for CPU training (not from a paper)."""

    arch: Arch = Arch.tiny
    out_channels: int = 64
    # Stem width, then one stage per further width at strides 4, 8, 16.
    widths: list[int] = field(default_factory=lambda: [16, 32, 64, 128])
    blocks: list[int] = field(default_factory=lambda: [1, 1, 1])


@dataclass
class ResNet18BackboneConfig(BackboneConfig):
    arch: Arch = Arch.resnet18


@dataclass
class ResNet50BackboneConfig(BackboneConfig):
    arch: Arch = Arch.resnet50


@dataclass
class SwinTBackboneConfig(BackboneConfig):
    """Swin-T, the paper's camera backbone (BEVFusion swint_v0p075 config values)."""

    arch: Arch = Arch.swin_t
    embed_dim: int = 96
    depths: list[int] = field(default_factory=lambda: [2, 2, 6, 2])
    num_heads: list[int] = field(default_factory=lambda: [3, 6, 12, 24])
    window_size: int = 7
    patch_size: int = 4
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    drop_path_rate: float = 0.2  # BEVFusion's Swin-T config
    attn_drop_rate: float = 0.0


# ---------------------------------------------------------------- view_transform/
@dataclass
class LSSConfig:
    """``models/camera/lss.py:LSSTransform`` (BEVFusion LSSTransform).

    ``in_channels`` is not configured: the detector passes the encoder's ``out_channels``.
    """

    _target_: str = "contrastalign.models.camera.lss.LSSTransform"
    out_channels: int = 80  # BEVFusion camera BEV channels (ConvFuser input 80 + 256)
    image_size: list[int] = field(default_factory=lambda: ["${image.height}", "${image.width}"])
    feature_stride: int = "${backbone.stride}"  # type: ignore[assignment]
    xbound: list[float] = "${grid.xbound}"  # type: ignore[assignment]
    ybound: list[float] = "${grid.ybound}"  # type: ignore[assignment]
    zbound: list[float] = "${grid.zbound}"  # type: ignore[assignment]
    dbound: list[float] = "${grid.dbound}"  # type: ignore[assignment]
    # Pool on a grid this many times finer than grid.xbound/ybound, then strided convs
    # (BEVFusion nuScenes: 2, pooled at 0.3 m, output 0.6 m).
    downsample: int = 1
    # fast (cached index_add_) | fused (cached sparse depth x context splat, no volume) |
    # sort_interval (BEVFusion's cumsum trick) | naive (reference)
    bev_pool: BevPool = BevPool.fast
    # BEVDepth-style LiDAR depth supervision (BEVDepth uses 3.0); 0 = off, as in BEVFusion.
    depth_loss_weight: float = 0.0


@dataclass
class DepthLSSConfig(LSSConfig):
    """``models/camera/depth_lss.py:DepthLSSTransform`` (BEVFusion DepthLSSTransform)."""

    _target_: str = "contrastalign.models.camera.depth_lss.DepthLSSTransform"
    depth_in_channels: int = 1  # the sparse LiDAR depth image
    dtransform_channels: list[int] = field(default_factory=lambda: [8, 32, 64])  # BEVFusion dtransform
    # Width of depthnet's two 3x3 convs; null = the image feature channels (BEVFusion).
    depthnet_channels: int | None = None


def register(cs: ConfigStore) -> None:
    cs.store(group="backbone", name="tiny_schema", node=TinyBackboneConfig)
    cs.store(group="backbone", name="resnet18_schema", node=ResNet18BackboneConfig)
    cs.store(group="backbone", name="resnet50_schema", node=ResNet50BackboneConfig)
    cs.store(group="backbone", name="swin_t_schema", node=SwinTBackboneConfig)
    cs.store(group="view_transform", name="lss_schema", node=LSSConfig)
    cs.store(group="view_transform", name="depth_lss_schema", node=DepthLSSConfig)
