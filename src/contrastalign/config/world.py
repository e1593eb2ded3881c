"""Schema of the synthetic world's knobs (``data.world``). Defaults are the tuned values."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class WorldConfig:
    # Objects are placed within this distance (m) of the ego.
    radius_m: float = 50.0
    # Mean number of labelled objects per scene (Poisson).
    objects_mean: float = 30.0
    # Unlabelled clutter (poles, buildings, vegetation-like blobs) per scene.
    clutter_mean: float = 25.0
    # Fraction of scenes at night (darker, noisier images).
    night_fraction: float = 0.2
    # Keyframes per scene, spaced ``keyframe_interval_s`` apart (nuScenes: 2 Hz keyframes).
    frames_per_scene: int = 8
    keyframe_interval_s: float = 0.5
    # LiDAR: HDL-32E-like, ray-cast.
    lidar_azimuth_steps: int = 1080
    lidar_max_range_m: float = 70.0
    lidar_range_noise_m: float = 0.02
    lidar_dropout: float = 0.05
    # Camera sensor noise (std in 0..255 units), day and night.
    image_noise_day: float = 3.0
    image_noise_night: float = 10.0
