"""Schema of training-time augmentation (``data.augment``), shared by every data source."""

from __future__ import annotations

from dataclasses import dataclass, field

from contrastalign.config.choices import MisalignMode


@dataclass
class AugmentConfig:
    """Training-time augmentation (BEVFusion / the paper's recipe as defaults).

    Image: resize factor range, crop, flip, rotation in degrees, tracked in post_rot/post_trans.
    LiDAR: global rotation (rad), scale, flip, translation std (m), tracked in lidar_aug.
    """

    enabled: bool = True
    # Image. Resize factors are relative to the width-fit scale (model width / source width).
    # BEVFusion on 900x1600 nuScenes -> 256x704 (fit 0.44): train [0.38, 0.55] = [0.864, 1.25]
    # relative, test 0.48 = 1.09 relative (conf/data/nuscenes.yaml sets those). The synthetic
    # world renders at the model size, so its test resize is 1.0 and the range is narrower.
    resize_lim: list[float] = field(default_factory=lambda: [0.94, 1.11])
    test_resize: float = 1.0
    bot_pct_lim: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rot_lim_deg: list[float] = field(default_factory=lambda: [-5.4, 5.4])
    image_flip: bool = True
    # LiDAR (BEVFusion: rotation +-pi/4, scale [0.9, 1.1], translation std 0.5, random flips).
    rot_range: list[float] = field(default_factory=lambda: [-0.785398, 0.785398])
    scale_range: list[float] = field(default_factory=lambda: [0.9, 1.1])
    translation_std: float = 0.5
    flip_x: bool = True
    flip_y: bool = True
    # Training-time misalignment: a robustness lever, off by default (the paper and the benchmark
    # train on clean data). With probability ``misalign_prob`` a sample's cam2lidar gets a random
    # rigid error of uniform magnitude in [0, misalign_rot_deg] degrees and [0, misalign_trans_m]
    # metres (random directions, one draw shared by the 6 cameras); with probability ``lag_prob``
    # its camera images come from up to ``lag_max_s`` seconds earlier. GT stays the keyframe's.
    # misalign_mode=graphbev_code instead draws the graphbev_code evaluation preset's noise
    # (Gaussian on the 9 rotation entries and the translation, one draw for the 6 cameras) with
    # its stds scaled by a per-sample factor uniform in [0, misalign_scale_max], so that the
    # magnitude spans zero to the evaluation's (data/misalign.py:RandomMisalign).
    misalign_prob: float = 0.0
    misalign_mode: MisalignMode = MisalignMode.rigid  # rigid | graphbev_code
    misalign_rot_deg: float = 0.0
    misalign_trans_m: float = 0.0
    misalign_scale_max: float = 1.0
    lag_prob: float = 0.0
    lag_max_s: float = 0.0
