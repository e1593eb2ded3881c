"""Schema of the synthetic world's knobs (``data.world``). Defaults are the tuned values.

See ``docs/data.md`` ("The synthetic world") for what every knob does. Per-class statistics
live in ``classes`` (one ``ClassSpec`` per detection class), so a preset can change e.g.
``data.world.classes.car.frequency=0.3`` from the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ClassSpec:
    """Statistics of one labelled class.

    ``moving_fraction`` / ``stopped_fraction`` give the motion state; the rest is parked.
    Vehicles: vehicle.moving / vehicle.stopped (in a lane, speed 0) / vehicle.parked (at the
    kerb or off the road). Pedestrians: moving / standing (stopped and parked both stand).
    Cycles: moving and stopped carry a rider (cycle.with_rider); parked ones have none.
    """

    # Share of labelled objects (normalised over classes).
    frequency: float
    # Mean (l, w, h) in metres, l along the heading.
    size: list[float]
    # Relative std of a per-instance scale factor (plus a 3 % per-dimension jitter).
    size_std: float
    moving_fraction: float = 0.0
    stopped_fraction: float = 0.0
    # Speed range (m/s) of moving instances, uniform.
    speed: list[float] = field(default_factory=lambda: [0.0, 0.0])
    # Instances with a dark, low-reflectivity finish (dark paint, dark clothes): darker in the
    # camera, weaker LiDAR returns (``lidar_dark_dropout``).
    dark_fraction: float = 0.0


def _default_classes() -> dict[str, ClassSpec]:
    # frequency: nuScenes v1.0-trainval annotation counts per detection class (approx.:
    # car 493k, truck 89k, bus 16k, trailer 25k, construction_vehicle 15k, pedestrian 208k,
    # motorcycle 13k, bicycle 12k, traffic_cone 98k, barrier 152k).
    # size: nuScenes mean (l, w, h) (mmdetection3d's nuScenes anchor sizes where it has them).
    # Motion fractions and speeds: rough nuScenes attribute shares, not an anchor constant.
    return {
        "car": ClassSpec(0.440, [4.63, 1.96, 1.73], 0.07, 0.40, 0.15, [3.0, 13.0], 0.15),
        "truck": ClassSpec(0.079, [6.74, 2.46, 2.73], 0.18, 0.30, 0.20, [3.0, 11.0], 0.05),
        "bus": ClassSpec(0.0145, [11.0, 2.94, 3.47], 0.08, 0.45, 0.35, [3.0, 10.0], 0.0),
        "trailer": ClassSpec(0.022, [12.01, 2.87, 3.82], 0.15, 0.25, 0.15, [3.0, 10.0], 0.05),
        "construction_vehicle": ClassSpec(0.013, [6.37, 2.85, 3.19], 0.12, 0.15, 0.25, [1.0, 4.0], 0.0),
        "pedestrian": ClassSpec(0.186, [0.73, 0.67, 1.77], 0.07, 0.60, 0.0, [0.8, 1.8], 0.2),
        "motorcycle": ClassSpec(0.011, [2.11, 0.77, 1.47], 0.08, 0.35, 0.15, [4.0, 13.0], 0.4),
        "bicycle": ClassSpec(0.0106, [1.70, 0.60, 1.28], 0.07, 0.30, 0.10, [2.5, 6.0], 0.1),
        "traffic_cone": ClassSpec(0.087, [0.41, 0.41, 1.07], 0.12),
        "barrier": ClassSpec(0.136, [0.50, 2.50, 0.98], 0.12),
    }


@dataclass
class WorldConfig:
    # ---------------------------------------------------------------- scenes and objects
    # Labelled boxes are kept within this xy distance (m) of the ego (nuScenes eval: <= 50 m).
    radius_m: float = 50.0
    # Expected labelled objects within ``radius_m`` of the ego at a keyframe.
    objects_mean: float = 30.0
    # Expected unlabelled clutter items (poles, trees, bushes, walls) per 2 * radius_m of road
    # (about those within ``radius_m``); buildings come on top (``building_probability``).
    clutter_mean: float = 25.0
    classes: dict[str, ClassSpec] = field(default_factory=_default_classes)
    # Class shares are ``frequency ** class_frequency_power``: 1 = nuScenes-like, 0 = uniform.
    class_frequency_power: float = 1.0
    # GT boxes are inset by this much (m) from the shape, so surface points with range noise
    # stay inside the box (num_lidar_pts), as a human annotator's box encloses the points.
    box_inset_m: float = 0.05
    # Fraction of scenes at night (darker, noisier images).
    night_fraction: float = 0.2
    # Keyframes per scene, spaced ``keyframe_interval_s`` apart (nuScenes: 2 Hz keyframes).
    frames_per_scene: int = 8
    keyframe_interval_s: float = 0.5
    # Objects never overlap from ``-max_lag_s`` to the last keyframe, so lagged renders
    # (temporal misalignment, up to 0.5 s in the benchmark) are collision-free too.
    max_lag_s: float = 1.0

    # ---------------------------------------------------------------- road layout
    # Main road curvature is uniform in [-max, max] (1/m); the ego and lanes follow it.
    road_curvature_max: float = 0.004
    # Probability of a perpendicular crossing road in the scene.
    crossing_probability: float = 0.5
    # Lanes per direction: uniform integer in [min, max].
    lanes_per_direction: list[int] = field(default_factory=lambda: [1, 2])
    lane_width_m: float = 3.5
    parking_probability: float = 0.7
    parking_width_m: float = 2.5
    sidewalk_width_m: float = 3.5
    # Per side of the main road: probability of a row of buildings behind the sidewalk.
    building_probability: float = 0.7

    # ---------------------------------------------------------------- ego
    ego_speed: list[float] = field(default_factory=lambda: [2.0, 12.0])
    ego_stopped_fraction: float = 0.2

    # ---------------------------------------------------------------- LiDAR (HDL-32E-like)
    # Velodyne HDL-32E (nuScenes LIDAR_TOP): 32 rings from -30.67 to +10.67 degrees.
    lidar_beams: int = 32
    lidar_elevation_deg: list[float] = field(default_factory=lambda: [-30.67, 10.67])
    lidar_azimuth_steps: int = 1080
    lidar_max_range_m: float = 70.0
    lidar_range_noise_m: float = 0.02
    # Base probability that a return is lost.
    lidar_dropout: float = 0.05
    # Extra loss probability at max range, growing with (range / max_range)^2, scaled by
    # (1 - reflectivity): dark, distant surfaces fade first.
    lidar_range_dropout: float = 0.25
    # Extra loss probability for dark instances (``ClassSpec.dark_fraction``).
    lidar_dark_dropout: float = 0.5

    # ---------------------------------------------------------------- cameras
    # Camera sensor noise (std in 0..255 units), day and night.
    image_noise_day: float = 3.0
    image_noise_night: float = 10.0
    # Night: ambient light level and the range (m) at which the ego's headlights fall to half.
    night_ambient: float = 0.06
    night_light_range_m: float = 18.0
    # 1: each class has its own palette and pattern (construction vehicles yellow with hazard
    # stripes, buses with window bands, ...), so the camera tells look-alike classes apart;
    # 0: every object takes a generic paint; between: that share of instances is class-typed.
    appearance_class_separation: float = 0.9
    # Relative colour jitter between instances of one class.
    appearance_instance_variation: float = 0.15
