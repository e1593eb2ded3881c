"""BEVFusion's ConvFuser, and the single-modality baselines.

ConvFuser (BEVFusion): ``Conv2d(sum(in), out, 3, padding=1, bias=False) -> BN -> ReLU`` applied to
``cat([camera_bev, lidar_bev], dim=1)``; nuScenes sizes: 80 + 256 -> 256.

Every fusion has the same interface (see ``docs/architecture.md``): it receives both BEVs (or
None for a modality it does not use), the batch and the targets, and returns a
``FusionOutput`` (fused BEV, named auxiliary losses, visualisation data). ``needs_camera`` /
``needs_lidar`` tell the detector which branches to build and run.
"""

from __future__ import annotations

import abc

import torch
from torch import nn

from contrastalign.models.types import FusionOutput

__all__ = ["Fusion", "ConvFuser", "ConcatFusion", "LidarOnlyFusion", "CameraOnlyFusion", "drop_camera"]


def drop_camera(camera_bev: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Camera-BEV dropout: in training, each sample's dense camera BEV (B, C, H, W) is zeroed
    on its way into the fuser with probability ``p`` (not rescaled: at inference the fuser sees
    it whole). A fuser trained this way cannot count on the dense camera BEV; an instance
    fusion's aligned features, sampled from the undropped map, still carry the camera."""
    if not training or p <= 0:
        return camera_bev
    keep = (torch.rand(camera_bev.shape[0], device=camera_bev.device) >= p).to(camera_bev.dtype)
    return camera_bev * keep[:, None, None, None]


def check_dropout(p: float) -> float:
    if not 0.0 <= float(p) < 1.0:
        raise ValueError(f"fusion.camera_dropout must be in [0, 1), got {p}")
    return float(p)


class Fusion(nn.Module, abc.ABC):
    needs_camera: bool = True
    needs_lidar: bool = True
    out_channels: int
    # The input channels [start, stop) of ``fuser``'s first conv that read the LiDAR BEV as it
    # is (every fuser here takes ``cat([camera_bev, lidar_bev, ...])``); None without a LiDAR
    # input. ``trainer.init_fuser=lidar`` copies a LiDAR-only fuser into them.
    lidar_input: tuple[int, int] | None = None
    # Set by the detector before each forward: whether the caller reads ``FusionOutput.viz``
    # (always in evaluation; in training only on the visualisation hook's steps).
    want_viz: bool = True

    @property
    def fuser_conv(self) -> nn.Conv2d | None:
        """The first conv of ``fuser`` (ConvFuser: Conv2d -> BN -> ReLU), whose input channels
        ``lidar_input`` indexes; None for a fusion without a ConvFuser."""
        fuser = getattr(self, "fuser", None)
        return fuser[0] if isinstance(fuser, ConvFuser) else None

    @abc.abstractmethod
    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        """camera_bev (B, C_cam, H, W) or None; lidar_bev (B, C_lidar, H, W) or None."""


class ConvFuser(nn.Sequential):
    """(B, sum(in_channels), H, W) -> (B, out_channels, H, W)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__(
            nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class ConcatFusion(Fusion):
    """``fusion=concat``: ConvFuser on ``cat([camera_bev, lidar_bev])``; ``camera_dropout``:
    training-time dropout of the camera BEV (``drop_camera``; 0 = BEVFusion)."""

    def __init__(
        self, camera_channels: int, lidar_channels: int, out_channels: int = 256, camera_dropout: float = 0.0
    ):
        super().__init__()
        self.out_channels = int(out_channels)
        self.camera_dropout = check_dropout(camera_dropout)
        self.fuser = ConvFuser(camera_channels + lidar_channels, out_channels)
        self.lidar_input = (int(camera_channels), int(camera_channels) + int(lidar_channels))

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        camera_bev = drop_camera(camera_bev, self.camera_dropout, self.training)
        return FusionOutput(bev=self.fuser(torch.cat([camera_bev, lidar_bev], dim=1)))


class LidarOnlyFusion(Fusion):
    """``fusion=lidar_only``: the LiDAR BEV alone (the camera branch is not built)."""

    needs_camera = False

    def __init__(self, camera_channels: int, lidar_channels: int, out_channels: int = 256):
        super().__init__()
        self.out_channels = int(out_channels)
        self.fuser = ConvFuser(lidar_channels, out_channels)
        self.lidar_input = (0, int(lidar_channels))

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        return FusionOutput(bev=self.fuser(lidar_bev))


class CameraOnlyFusion(Fusion):
    """``fusion=camera_only``: the camera BEV alone (the LiDAR branch is not built)."""

    needs_lidar = False

    def __init__(self, camera_channels: int, lidar_channels: int, out_channels: int = 256):
        super().__init__()
        self.out_channels = int(out_channels)
        self.fuser = ConvFuser(camera_channels, out_channels)

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        return FusionOutput(bev=self.fuser(camera_bev))
