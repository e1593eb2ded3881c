"""Detection classes and attributes, as the nuScenes devkit names and orders them.

Pure Python (no imports), so that ``evaluation/metrics.py`` can use it from an environment
that has only NumPy (the nuscenes-devkit parity venv).
"""

# nuscenes-devkit eval/detection/constants.py DETECTION_NAMES, in the devkit's order.
CLASSES: tuple[str, ...] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)
CLASS_TO_ID: dict[str, int] = {c: i for i, c in enumerate(CLASSES)}

# nuScenes attribute names (attribute.json); index -1 means "no attribute".
ATTRIBUTES: tuple[str, ...] = (
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "cycle.with_rider",
    "cycle.without_rider",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)
ATTRIBUTE_TO_ID: dict[str, int] = {a: i for i, a in enumerate(ATTRIBUTES)}
NO_ATTRIBUTE = -1

# nuScenes general category -> detection class (devkit utils.splits/category_to_detection_name).
CATEGORY_TO_CLASS: dict[str, str] = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

CAMERAS: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)

# One RGB colour per class, for visualisation (rerun, TensorBoard).
CLASS_COLORS: tuple[tuple[int, int, int], ...] = (
    (255, 158, 0),  # car
    (255, 99, 71),  # truck
    (255, 127, 80),  # bus
    (255, 140, 0),  # trailer
    (233, 150, 70),  # construction_vehicle
    (0, 0, 230),  # pedestrian
    (255, 61, 99),  # motorcycle
    (220, 20, 60),  # bicycle
    (47, 79, 79),  # traffic_cone
    (112, 128, 144),  # barrier
)
