"""Schema of training-time augmentation (``data.augment``), shared by every data source."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class AugmentConfig:
    """Training-time augmentation (BEVFusion / the paper's recipe as defaults).

    Image: resize factor range, crop, flip, rotation in degrees, tracked in post_rot/post_trans.
    LiDAR: global rotation (rad), scale, flip, translation std (m), tracked in lidar_aug.
    """

    enabled: bool = True
    # Image. ``resize_lim`` is relative to the size that fits the model input; BEVFusion's
    # absolute [0.38, 0.55] on 900x1600 nuScenes equals about [0.79, 1.15] of the 0.48 fit.
    resize_lim: list[float] = field(default_factory=lambda: [0.94, 1.11])
    bot_pct_lim: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rot_lim_deg: list[float] = field(default_factory=lambda: [-5.4, 5.4])
    image_flip: bool = True
    # LiDAR (BEVFusion: rotation +-pi/4, scale [0.9, 1.1], translation std 0.5, random flips).
    rot_range: list[float] = field(default_factory=lambda: [-0.785398, 0.785398])
    scale_range: list[float] = field(default_factory=lambda: [0.9, 1.1])
    translation_std: float = 0.5
    flip_x: bool = True
    flip_y: bool = True
