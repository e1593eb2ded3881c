"""The nuScenes detection metric (mAP, TP errors, NDS), in NumPy only.

This module reproduces nuscenes-devkit 1.2.0 (``eval/detection``, config ``detection_cvpr_2019``):
``filter_eval_boxes``, ``accumulate``, ``calc_ap``, ``calc_tp`` and ``DetectionMetrics``. It
imports only NumPy, the standard library and ``contrastalign.classes``, so that
``tools/parity/compare.py`` can run it beside the devkit in a venv with numpy<2 and no torch.
``docs/evaluation.md`` lists every rule with its source and the (few) places we differ.

Inputs are per sample, keyed by a sample token, all in one frame per sample with z vertical:
normally the sample's **LiDAR frame**; the global frame (``transformed``) where numbers must
equal the devkit's on real nuScenes, whose LiDAR frame is tilted (docs/evaluation.md, "Frames"):

- :class:`SampleGroundTruth`: ``boxes (M, 9)`` ``(x, y, z, l, w, h, yaw, vx, vy)`` (velocity may
  be NaN), ``labels (M,)`` ids into ``classes.CLASSES``, ``attributes (M,)`` ids into
  ``classes.ATTRIBUTES`` (-1 = none), ``num_pts (M,)`` LiDAR + radar points, ``ego_xy (2,)`` the
  ego position in the same frame, optional ``bike_racks (R, >=7)``;
- :class:`SamplePredictions`: ``boxes (K, 9)``, ``scores (K,)``, ``labels (K,)``, optional
  ``attributes (K,)`` (assigned from speed and class, as mmdet3d does, when not given).

Samples are processed in the insertion order of the ``predictions`` mapping, and boxes in array
order within a sample, as the devkit processes its results file (``EvalBoxes`` keeps the file's
order). The order decides only between predictions of equal score: the later one comes first
(docs/evaluation.md, "Sample order and ties").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from contrastalign.classes import ATTRIBUTE_TO_ID, ATTRIBUTES, CLASSES, NO_ATTRIBUTE

__all__ = [
    "TP_METRICS",
    "TP_METRIC_ABBREV",
    "DetectionConfig",
    "MetricInputError",
    "SampleGroundTruth",
    "SamplePredictions",
    "ClassCurve",
    "DetectionResult",
    "default_attributes",
    "gt_eval_mask",
    "pred_eval_mask",
    "check_same_samples",
    "evaluate",
]

# devkit eval/detection/constants.py TP_METRICS, in its order.
TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
TP_METRIC_ABBREV: dict[str, str] = {
    "trans_err": "ATE",
    "scale_err": "ASE",
    "orient_err": "AOE",
    "vel_err": "AVE",
    "attr_err": "AAE",
}
# devkit DetectionMetricData.nelem: precision/recall are resampled on 101 recall points.
NUM_RECALL_POINTS = 101
# devkit DetectionEval.evaluate: these TP errors are undefined for the class (NaN, then nanmean).
UNDEFINED_TP_ERRORS: dict[str, frozenset[str]] = {
    "traffic_cone": frozenset({"attr_err", "vel_err", "orient_err"}),
    "barrier": frozenset({"attr_err", "vel_err"}),
}
# devkit algo.accumulate: "Barrier orientation is only determined up to 180 degree".
YAW_PERIOD_PI_CLASSES: frozenset[str] = frozenset({"barrier"})

# mmdet3d NuScenesMetric.DefaultAttribute: the attribute a class gets when speed says nothing.
_DEFAULT_ATTRIBUTE: dict[str, str] = {
    "car": "vehicle.parked",
    "truck": "vehicle.parked",
    "bus": "vehicle.moving",
    "trailer": "vehicle.parked",
    "construction_vehicle": "vehicle.parked",
    "pedestrian": "pedestrian.moving",
    "motorcycle": "cycle.without_rider",
    "bicycle": "cycle.without_rider",
    "traffic_cone": "",
    "barrier": "",
}
_MOVING_ATTRIBUTE = {c: "vehicle.moving" for c in ("car", "construction_vehicle", "bus", "truck", "trailer")}
_MOVING_ATTRIBUTE.update({"bicycle": "cycle.with_rider", "motorcycle": "cycle.with_rider"})
_STATIC_ATTRIBUTE = {"pedestrian": "pedestrian.standing", "bus": "vehicle.stopped"}
_BIKE_CLASSES = ("bicycle", "motorcycle")


class MetricInputError(ValueError):
    """An input to the metric is malformed; the message names the sample token and the field."""


def _default_class_range() -> dict[str, float]:
    # devkit configs/detection_cvpr_2019.json "class_range" (metres, xy distance to the ego).
    return {
        "car": 50.0,
        "truck": 50.0,
        "bus": 50.0,
        "trailer": 50.0,
        "construction_vehicle": 50.0,
        "pedestrian": 40.0,
        "motorcycle": 40.0,
        "bicycle": 40.0,
        "traffic_cone": 30.0,
        "barrier": 30.0,
    }


@dataclass(frozen=True)
class DetectionConfig:
    """Metric settings. Defaults are nuscenes-devkit 1.2.0 ``detection_cvpr_2019.json``.

    Attributes:
        class_range: per-class evaluation range (m); a box is kept if ``ego_dist < range``.
        dist_ths: centre-distance matching thresholds (m); AP is averaged over them.
        dist_th_tp: the threshold whose matches give the TP errors (must be in ``dist_ths``).
        min_recall, min_precision: AP and TP errors ignore recall <= min_recall; AP clips
            precision at min_precision.
        max_boxes_per_sample: the devkit refuses result files with more predictions in a
            sample; ``None`` lifts the limit (then the result is no longer a valid submission).
        mean_ap_weight: weight of mAP in NDS (against one per TP error).
        attr_speed_threshold: m/s; above it a predicted box without attributes is "moving"
            (mmdet3d ``NuScenesMetric._format_lidar_bbox``).
    """

    class_range: dict[str, float] = field(default_factory=_default_class_range)
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)  # detection_cvpr_2019.json "dist_ths"
    dist_th_tp: float = 2.0  # "dist_th_tp"
    min_recall: float = 0.1  # "min_recall"
    min_precision: float = 0.1  # "min_precision"
    max_boxes_per_sample: int | None = 500  # "max_boxes_per_sample"
    mean_ap_weight: int = 5  # "mean_ap_weight"
    attr_speed_threshold: float = 0.2  # mmdet3d nuscenes_metric.py, speed > 0.2 m/s

    def validate(self) -> None:
        if set(self.class_range) != set(CLASSES):
            missing = sorted(set(CLASSES) - set(self.class_range))
            extra = sorted(set(self.class_range) - set(CLASSES))
            raise MetricInputError(
                f"DetectionConfig.class_range must name exactly the 10 classes of classes.CLASSES "
                f"(missing {missing}, unknown {extra})"
            )
        if self.dist_th_tp not in self.dist_ths:
            raise MetricInputError(
                f"DetectionConfig.dist_th_tp={self.dist_th_tp} must be one of dist_ths={self.dist_ths}"
            )
        if not 0 <= self.min_precision < 1 or not 0 <= self.min_recall <= 1:
            raise MetricInputError(
                "DetectionConfig.min_precision must lie in [0, 1) and min_recall in [0, 1] "
                f"(got {self.min_precision}, {self.min_recall})"
            )

    @property
    def range_by_label(self) -> np.ndarray:
        """(10,) evaluation range per class id."""
        return np.array([float(self.class_range[c]) for c in CLASSES])


def _int_array(value, name: str, token: str, owner: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(arr == np.round(arr)):
            raise MetricInputError(
                f"sample {token!r}: {owner}.{name} must hold integers (got dtype {arr.dtype})"
            )
    return arr.astype(np.int64).reshape(-1)


def _check_boxes(boxes: np.ndarray, token: str, owner: str) -> None:
    if boxes.ndim != 2 or boxes.shape[1] != 9:
        raise MetricInputError(
            f"sample {token!r}: {owner}.boxes has shape {boxes.shape}, expected (N, 9) "
            "(x, y, z, l, w, h, yaw, vx, vy) in the LiDAR frame"
        )
    if not np.all(np.isfinite(boxes[:, :7])):
        raise MetricInputError(
            f"sample {token!r}: {owner}.boxes has non-finite position, size or yaw (only velocity may be NaN)"
        )
    if len(boxes) and np.any(boxes[:, 3:6] <= 0):
        raise MetricInputError(
            f"sample {token!r}: {owner}.boxes has non-positive sizes (l, w, h must be > 0)"
        )


def _check_length(arr: np.ndarray, n: int, name: str, token: str, owner: str) -> None:
    if len(arr) != n:
        raise MetricInputError(
            f"sample {token!r}: {owner}.{name} has length {len(arr)}, expected {n} (one per box)"
        )


def _check_labels(labels: np.ndarray, token: str, owner: str) -> None:
    if len(labels) and (labels.min() < 0 or labels.max() >= len(CLASSES)):
        raise MetricInputError(
            f"sample {token!r}: {owner}.labels must be class ids in [0, {len(CLASSES)}) (classes.CLASSES)"
        )


def _check_attributes(attributes: np.ndarray, token: str, owner: str) -> None:
    if len(attributes) and (attributes.min() < NO_ATTRIBUTE or attributes.max() >= len(ATTRIBUTES)):
        raise MetricInputError(
            f"sample {token!r}: {owner}.attributes must be ids in [0, {len(ATTRIBUTES)}) "
            "(classes.ATTRIBUTES) or -1 for none"
        )


def _rigid_rotation(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise MetricInputError(f"{name} must be a finite (4, 4) rigid transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise MetricInputError(
            f"{name} must be a rigid transform (a rotation and a translation, no scale or mirror)"
        )
    return T


def _transform_boxes(boxes: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, >=7) boxes into another frame by a rigid ``T``. A box stores only its heading and
    velocity in its frame's xy plane; each is rotated as ``(a, b, 0)`` and projected on the new
    xy plane (how mmdet3d writes LiDAR-frame detections as nuScenes results)."""
    R, t = T[:3, :3], T[:3, 3]
    zeros = np.zeros(len(boxes))
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ R.T + t
    heading = np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), zeros], 1) @ R.T
    out[:, 6] = np.arctan2(heading[:, 1], heading[:, 0])
    if boxes.shape[1] >= 9:
        out[:, 7:9] = (np.stack([boxes[:, 7], boxes[:, 8], zeros], 1) @ R.T)[:, :2]
    return out


@dataclass(frozen=True)
class SampleGroundTruth:
    """Ground truth of one sample, in one frame, normally its LiDAR frame (M boxes, R bike racks).

    Attributes:
        boxes: (M, 9) ``(x, y, z, l, w, h, yaw, vx, vy)``; z is the box centre; velocity in m/s
            may be NaN (nuScenes has none for single-frame instances).
        labels: (M,) ids into ``classes.CLASSES``.
        attributes: (M,) ids into ``classes.ATTRIBUTES``; -1 = none (no attribute error then).
        num_pts: (M,) LiDAR + radar points in each box; boxes with 0 are not evaluated
            (negative values, e.g. -1 for "unknown", are kept, as in the devkit).
        ego_xy: (2,) the ego vehicle's position in this frame; a box's ego distance is the xy
            distance of its centre to it.
        bike_racks: (R, >=7) ``(x, y, z, l, w, h, yaw, ...)`` bike-rack boxes; bicycles and
            motorcycles (GT and predicted) whose centre lies inside one are not evaluated.
    """

    boxes: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray
    num_pts: np.ndarray
    ego_xy: np.ndarray
    bike_racks: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64)
        object.__setattr__(self, "boxes", boxes.reshape(0, 9) if boxes.size == 0 else boxes)
        object.__setattr__(self, "ego_xy", np.asarray(self.ego_xy, dtype=np.float64).reshape(-1))
        racks = np.asarray(self.bike_racks, dtype=np.float64)
        object.__setattr__(self, "bike_racks", racks.reshape(0, 7) if racks.size == 0 else racks)

    @classmethod
    def from_sample(
        cls, sample, frame: str = "lidar", bike_racks: np.ndarray | None = None
    ) -> SampleGroundTruth:
        """From a ``data.sample.Sample`` (duck-typed, so this module needs no import of it).

        Args:
            sample: an un-augmented ``Sample`` (``lidar_aug`` identity).
            frame: "lidar" keeps the sample's LiDAR frame; "global" maps boxes and ego position
                to the nuScenes global frame, where the devkit measures distances (nuScenes'
                LIDAR_TOP is tilted 1-2 degrees against the global xy plane; see
                :meth:`transformed` and docs/evaluation.md, "Frames").
            bike_racks: (R, >=7) bike-rack boxes in the sample's LiDAR frame, if any.
        """
        if not np.allclose(np.asarray(sample.lidar_aug), np.eye(4)):
            raise MetricInputError(
                f"sample {sample.token!r}: lidar_aug is not identity; evaluate un-augmented samples "
                "(the ego position is given in the original LiDAR frame)"
            )
        if frame not in ("lidar", "global"):
            raise MetricInputError(
                f"sample {sample.token!r}: frame must be 'lidar' or 'global', got {frame!r}"
            )
        radar = sample.num_radar_pts if sample.num_radar_pts is not None else 0
        gt = cls(
            boxes=sample.boxes,
            labels=sample.labels,
            attributes=sample.attributes,
            num_pts=np.asarray(sample.num_lidar_pts) + np.asarray(radar),
            ego_xy=sample.ego_xy,
            bike_racks=np.zeros((0, 7)) if bike_racks is None else bike_racks,
        )
        if frame == "global":
            gt = gt.transformed(sample.lidar2global, ego_xy=np.asarray(sample.ego2global)[:2, 3])
        return gt

    def transformed(self, T: np.ndarray, ego_xy: np.ndarray) -> SampleGroundTruth:
        """The same ground truth in another frame: ``T (4, 4)`` rigid, this frame -> the new
        one (e.g. ``lidar2global``); ``ego_xy (2,)`` the ego position in the new frame (for the
        nuScenes global frame: the ego pose's translation, ``ego2global[:2, 3]``).

        A 9-number box has no roll or pitch: its heading ``(cos yaw, sin yaw, 0)`` is rotated
        and projected. That recovers the devkit's global yaw exactly for boxes level in this
        frame (nuscenes-mini2's are: tools/parity agrees to 1e-13), and to second order in the
        tilt between box and frame otherwise (docs/evaluation.md, "Frames")."""
        T = _rigid_rotation(T, "SampleGroundTruth.transformed: T")
        return replace(
            self,
            boxes=_transform_boxes(self.boxes, T),
            ego_xy=np.asarray(ego_xy, dtype=np.float64),
            bike_racks=_transform_boxes(self.bike_racks, T),
        )

    def validated(self, token: str) -> SampleGroundTruth:
        """A copy with integer arrays coerced; raises ``MetricInputError`` naming ``token``."""
        owner = "SampleGroundTruth"
        _check_boxes(self.boxes, token, owner)
        m = len(self.boxes)
        labels = _int_array(self.labels, "labels", token, owner)
        attributes = _int_array(self.attributes, "attributes", token, owner)
        num_pts = _int_array(self.num_pts, "num_pts", token, owner)
        for name, arr in (("labels", labels), ("attributes", attributes), ("num_pts", num_pts)):
            _check_length(arr, m, name, token, owner)
        _check_labels(labels, token, owner)
        _check_attributes(attributes, token, owner)
        if self.ego_xy.shape != (2,) or not np.all(np.isfinite(self.ego_xy)):
            raise MetricInputError(
                f"sample {token!r}: {owner}.ego_xy must be 2 finite numbers, got {self.ego_xy}"
            )
        racks = self.bike_racks
        if racks.ndim != 2 or racks.shape[1] < 7 or not np.all(np.isfinite(racks[:, :7])):
            raise MetricInputError(
                f"sample {token!r}: {owner}.bike_racks must be (R, >=7) finite (x, y, z, l, w, h, yaw), "
                f"got shape {racks.shape}"
            )
        return SampleGroundTruth(
            boxes=self.boxes,
            labels=labels,
            attributes=attributes,
            num_pts=num_pts,
            ego_xy=self.ego_xy,
            bike_racks=racks,
        )

    def subset(self, mask: np.ndarray) -> SampleGroundTruth:
        """The boxes where ``mask (M,)`` is True; ego position and bike racks are kept."""
        mask = np.asarray(mask, dtype=bool)
        return SampleGroundTruth(
            boxes=self.boxes[mask],
            labels=np.asarray(self.labels)[mask],
            attributes=np.asarray(self.attributes)[mask],
            num_pts=np.asarray(self.num_pts)[mask],
            ego_xy=self.ego_xy,
            bike_racks=self.bike_racks,
        )


@dataclass(frozen=True)
class SamplePredictions:
    """Detections of one sample, in the frame of its ground truth (K boxes).

    Attributes:
        boxes: (K, 9) ``(x, y, z, l, w, h, yaw, vx, vy)`` as for the ground truth.
        scores: (K,) confidences; higher is more confident (the devkit treats a score of
            exactly 0 as "not detected" when it finds the highest recall reached).
        labels: (K,) ids into ``classes.CLASSES``.
        attributes: (K,) ids into ``classes.ATTRIBUTES`` (-1 = none), or None to assign them
            from class and speed with :func:`default_attributes`.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    attributes: np.ndarray | None = None

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64)
        object.__setattr__(self, "boxes", boxes.reshape(0, 9) if boxes.size == 0 else boxes)
        object.__setattr__(self, "scores", np.asarray(self.scores, dtype=np.float64).reshape(-1))

    @classmethod
    def empty(cls) -> SamplePredictions:
        """A sample with no detections."""
        return cls(boxes=np.zeros((0, 9)), scores=np.zeros(0), labels=np.zeros(0, dtype=np.int64))

    def transformed(self, T: np.ndarray) -> SamplePredictions:
        """The same detections in another frame, ``T (4, 4)`` rigid (e.g. ``lidar2global``).

        Headings and velocities ``(a, b)`` are rotated as ``(a, b, 0)``, as mmdet3d does when
        it writes LiDAR-frame detections as nuScenes results; attributes are kept as given."""
        T = _rigid_rotation(T, "SamplePredictions.transformed: T")
        return replace(self, boxes=_transform_boxes(self.boxes, T))

    def validated(self, token: str, config: DetectionConfig) -> SamplePredictions:
        """A copy with integer arrays coerced and attributes filled in; raises ``MetricInputError``."""
        owner = "SamplePredictions"
        _check_boxes(self.boxes, token, owner)
        k = len(self.boxes)
        if config.max_boxes_per_sample is not None and k > config.max_boxes_per_sample:
            raise MetricInputError(
                f"sample {token!r}: {k} predictions, but the nuScenes detection benchmark allows at most "
                f"{config.max_boxes_per_sample} per sample; keep the top-scoring ones, or set "
                "DetectionConfig(max_boxes_per_sample=None) for an unofficial evaluation"
            )
        labels = _int_array(self.labels, "labels", token, owner)
        _check_length(labels, k, "labels", token, owner)
        _check_length(self.scores, k, "scores", token, owner)
        _check_labels(labels, token, owner)
        if not np.all(np.isfinite(self.scores)):
            raise MetricInputError(f"sample {token!r}: {owner}.scores has non-finite values")
        if self.attributes is None:
            attributes = default_attributes(self.boxes, labels, config.attr_speed_threshold)
        else:
            attributes = _int_array(self.attributes, "attributes", token, owner)
            _check_length(attributes, k, "attributes", token, owner)
            _check_attributes(attributes, token, owner)
        return SamplePredictions(boxes=self.boxes, scores=self.scores, labels=labels, attributes=attributes)

    def subset(self, mask: np.ndarray) -> SamplePredictions:
        """The detections where ``mask (K,)`` is True."""
        mask = np.asarray(mask, dtype=bool)
        attrs = None if self.attributes is None else np.asarray(self.attributes)[mask]
        return SamplePredictions(
            boxes=self.boxes[mask],
            scores=self.scores[mask],
            labels=np.asarray(self.labels)[mask],
            attributes=attrs,
        )


def default_attributes(boxes: np.ndarray, labels: np.ndarray, speed_threshold: float = 0.2) -> np.ndarray:
    """Attribute ids for predictions that have none, the way mmdet3d assigns them.

    Args:
        boxes: (K, 9) boxes; the speed is ``hypot(vx, vy)`` (a NaN speed counts as slow).
        labels: (K,) class ids.
        speed_threshold: m/s; strictly faster boxes are "moving".

    Returns:
        (K,) int64 ids into ``classes.ATTRIBUTES``, -1 for barrier and traffic_cone.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    speed = np.sqrt(boxes[:, 7] ** 2 + boxes[:, 8] ** 2)
    moving = speed > speed_threshold  # NaN > t is False: mmdet3d's else branch
    out = np.full(len(labels), NO_ATTRIBUTE, dtype=np.int64)
    for cid, cname in enumerate(CLASSES):
        sel = labels == cid
        if not sel.any():
            continue
        fast = _MOVING_ATTRIBUTE.get(cname, _DEFAULT_ATTRIBUTE[cname])
        slow = _STATIC_ATTRIBUTE.get(cname, _DEFAULT_ATTRIBUTE[cname])
        fast_id = ATTRIBUTE_TO_ID[fast] if fast else NO_ATTRIBUTE
        slow_id = ATTRIBUTE_TO_ID[slow] if slow else NO_ATTRIBUTE
        out[sel] = np.where(moving[sel], fast_id, slow_id)
    return out


def _ego_dist(boxes: np.ndarray, ego_xy: np.ndarray) -> np.ndarray:
    dx = boxes[:, 0] - ego_xy[0]
    dy = boxes[:, 1] - ego_xy[1]
    return np.sqrt(dx * dx + dy * dy)


def _in_bike_rack(boxes: np.ndarray, labels: np.ndarray, racks: np.ndarray) -> np.ndarray:
    """(N,) True for bicycles/motorcycles whose 3-D centre lies in a rack (bounds inclusive,
    as the devkit's ``points_in_box``)."""
    out = np.zeros(len(boxes), dtype=bool)
    bikes = np.isin(labels, [CLASSES.index(c) for c in _BIKE_CLASSES])
    if not bikes.any() or len(racks) == 0:
        return out
    d = boxes[bikes, None, :3] - racks[None, :, :3]  # (B, R, 3)
    c, s = np.cos(racks[:, 6]), np.sin(racks[:, 6])
    along = c * d[..., 0] + s * d[..., 1]
    across = -s * d[..., 0] + c * d[..., 1]
    inside = (
        (np.abs(along) <= racks[:, 3] / 2)
        & (np.abs(across) <= racks[:, 4] / 2)
        & (np.abs(d[..., 2]) <= racks[:, 5] / 2)
    )
    out[bikes] = inside.any(1)
    return out


def gt_eval_mask(gt: SampleGroundTruth, config: DetectionConfig) -> np.ndarray:
    """(M,) True for the GT boxes the metric evaluates: in class range (strict), with
    points (``num_pts != 0``), and not a bike in a bike rack (devkit ``filter_eval_boxes``)."""
    labels = np.asarray(gt.labels, dtype=np.int64)
    keep = _ego_dist(gt.boxes, gt.ego_xy) < config.range_by_label[labels]
    keep &= np.asarray(gt.num_pts) != 0
    keep &= ~_in_bike_rack(gt.boxes, labels, gt.bike_racks)
    return keep


def pred_eval_mask(pred: SamplePredictions, gt: SampleGroundTruth, config: DetectionConfig) -> np.ndarray:
    """(K,) True for the predictions the metric evaluates: in class range (strict) from the
    sample's ego position, and not a bike in one of the sample's bike racks."""
    labels = np.asarray(pred.labels, dtype=np.int64)
    keep = _ego_dist(pred.boxes, gt.ego_xy) < config.range_by_label[labels]
    keep &= ~_in_bike_rack(pred.boxes, labels, gt.bike_racks)
    return keep


@dataclass(frozen=True)
class ClassCurve:
    """One class at one matching threshold, on the devkit's 101 recall points.

    ``precision`` and ``confidence`` are interpolated on ``recall = linspace(0, 1, 101)``
    (0 past the highest recall reached). ``errors`` maps each TP metric name to its
    (101,) cumulative-mean error curve; it is only filled at ``dist_th_tp``.
    """

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    errors: dict[str, np.ndarray]

    @classmethod
    def no_predictions(cls) -> ClassCurve:
        # devkit DetectionMetricData.no_predictions: used without GT, or without any match.
        n = NUM_RECALL_POINTS
        return cls(
            recall=np.linspace(0, 1, n),
            precision=np.zeros(n),
            confidence=np.zeros(n),
            errors={m: np.ones(n) for m in TP_METRICS},
        )

    @property
    def max_recall_ind(self) -> int:
        """Index of the highest recall reached: the last recall point with confidence != 0."""
        nz = np.nonzero(self.confidence)[0]
        return int(nz[-1]) if len(nz) else 0

    def average_precision(self, min_recall: float, min_precision: float) -> float:
        """devkit ``calc_ap``: mean precision above ``min_recall``, clipped at ``min_precision``."""
        prec = self.precision[round(100 * min_recall) + 1 :] - min_precision
        prec[prec < 0] = 0
        return float(np.mean(prec)) / (1.0 - min_precision)

    def tp_error(self, min_recall: float, metric: str) -> float:
        """devkit ``calc_tp``: mean error from just above ``min_recall`` to the highest recall
        reached; 1.0 when that recall is not above ``min_recall``."""
        first = round(100 * min_recall) + 1
        last = self.max_recall_ind
        if last < first:
            return 1.0
        return float(np.mean(self.errors[metric][first : last + 1]))


@dataclass(frozen=True)
class DetectionResult:
    """The metric's output. Threshold keys are the floats of ``DetectionConfig.dist_ths``;
    TP metric keys are the devkit's names (``TP_METRICS``).

    Attributes:
        ap: class -> threshold -> AP.
        class_tp_errors: class -> TP metric -> error (NaN where undefined for the class).
        mean_ap_per_class: class -> mean AP over the thresholds.
        tp_errors: TP metric -> nanmean over classes.
        tp_scores: TP metric -> max(0, 1 - error).
        mean_ap: mAP; nds: the nuScenes detection score.
        num_gt, num_pred: class -> number of evaluated (filtered) GT boxes / predictions.
        curves: (class, threshold) -> :class:`ClassCurve`.
    """

    ap: dict[str, dict[float, float]]
    class_tp_errors: dict[str, dict[str, float]]
    mean_ap_per_class: dict[str, float]
    tp_errors: dict[str, float]
    tp_scores: dict[str, float]
    mean_ap: float
    nds: float
    num_gt: dict[str, int]
    num_pred: dict[str, int]
    curves: dict[tuple[str, float], ClassCurve] = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-serialisable summary (NaN where the devkit gives NaN)::

        {"mAP", "NDS",
         "per_class": {cls: {"AP", "ATE", "ASE", "AOE", "AVE", "AAE", "num_gt", "num_pred"}},
         "tp_errors": {"ATE", "ASE", "AOE", "AVE", "AAE"},
         "ap_by_threshold": {"0.5": {cls: AP}, "1.0": ..., "2.0": ..., "4.0": ...}}
        """
        per_class = {}
        for c in CLASSES:
            entry = {"AP": float(self.mean_ap_per_class[c])}
            entry.update({TP_METRIC_ABBREV[m]: float(self.class_tp_errors[c][m]) for m in TP_METRICS})
            entry.update({"num_gt": int(self.num_gt[c]), "num_pred": int(self.num_pred[c])})
            per_class[c] = entry
        thresholds = next(iter(self.ap.values())).keys()
        return {
            "mAP": float(self.mean_ap),
            "NDS": float(self.nds),
            "per_class": per_class,
            "tp_errors": {TP_METRIC_ABBREV[m]: float(self.tp_errors[m]) for m in TP_METRICS},
            "ap_by_threshold": {
                str(float(th)): {c: float(self.ap[c][th]) for c in CLASSES} for th in thresholds
            },
        }


@dataclass
class _Evaluated:
    """All samples' evaluated boxes, concatenated in the order of the predictions mapping."""

    gt_sample: np.ndarray  # (G,) sample index
    gt_boxes: np.ndarray  # (G, 9)
    gt_labels: np.ndarray
    gt_attrs: np.ndarray
    pred_sample: np.ndarray  # (P,)
    pred_boxes: np.ndarray  # (P, 9)
    pred_labels: np.ndarray
    pred_attrs: np.ndarray
    pred_scores: np.ndarray
    tokens: list[str] = field(default_factory=list)  # the sample index -> token


def check_same_samples(ground_truth: Mapping, predictions: Mapping) -> None:
    """Both mappings must be keyed by the same token strings (the devkit asserts this too)."""
    for name, mapping in (("ground_truth", ground_truth), ("predictions", predictions)):
        bad = [t for t in mapping if not isinstance(t, str)]
        if bad:
            raise MetricInputError(f"{name} must be keyed by sample token strings, got keys {bad[:3]!r}")
    missing = sorted(set(ground_truth) - set(predictions))
    extra = sorted(set(predictions) - set(ground_truth))
    if missing or extra:
        raise MetricInputError(
            "ground_truth and predictions must cover the same samples (as the devkit requires): "
            f"{len(missing)} samples have no predictions entry (e.g. {missing[:3]}), {len(extra)} predicted "
            f"samples have no ground truth (e.g. {extra[:3]}); pass SamplePredictions.empty() for samples "
            "without detections"
        )


def _collect(
    ground_truth: Mapping[str, SampleGroundTruth],
    predictions: Mapping[str, SamplePredictions],
    config: DetectionConfig,
) -> _Evaluated:
    check_same_samples(ground_truth, predictions)
    parts: dict[str, list] = {k: [] for k in _Evaluated.__dataclass_fields__ if k != "tokens"}
    # The devkit's accumulate walks its prediction EvalBoxes in insertion (results-file) order;
    # the GT order across samples changes nothing (matching stays within a sample).
    tokens = list(predictions)
    for si, token in enumerate(tokens):
        gt = ground_truth[token]
        pred = predictions[token]
        if not isinstance(gt, SampleGroundTruth):
            raise MetricInputError(
                f"sample {token!r}: ground truth must be a SampleGroundTruth, got {type(gt)}"
            )
        if not isinstance(pred, SamplePredictions):
            raise MetricInputError(
                f"sample {token!r}: predictions must be SamplePredictions, got {type(pred)}"
            )
        gt = gt.validated(token)
        pred = pred.validated(token, config)
        g = gt_eval_mask(gt, config)
        p = pred_eval_mask(pred, gt, config)
        parts["gt_sample"].append(np.full(int(g.sum()), si, dtype=np.int64))
        parts["gt_boxes"].append(gt.boxes[g])
        parts["gt_labels"].append(gt.labels[g])
        parts["gt_attrs"].append(gt.attributes[g])
        parts["pred_sample"].append(np.full(int(p.sum()), si, dtype=np.int64))
        parts["pred_boxes"].append(pred.boxes[p])
        parts["pred_labels"].append(pred.labels[p])
        parts["pred_attrs"].append(pred.attributes[p])
        parts["pred_scores"].append(pred.scores[p])
    empty = {"gt_boxes": np.zeros((0, 9)), "pred_boxes": np.zeros((0, 9)), "pred_scores": np.zeros(0)}
    arrays = {
        k: np.concatenate(v) if v else empty.get(k, np.zeros(0, dtype=np.int64)) for k, v in parts.items()
    }
    return _Evaluated(**arrays, tokens=list(tokens))


def _cummean(x: np.ndarray) -> np.ndarray:
    """NaN-aware running mean (devkit ``cummean``): NaNs are skipped, positions before the
    first number are 0, and an all-NaN input gives ones (the error then counts as maximal)."""
    nan = np.isnan(x)
    if nan.all():
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(float))
    counts = np.cumsum(~nan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def _yaw_error(yaw_gt: np.ndarray, yaw_pred: np.ndarray, period: float) -> np.ndarray:
    """|smallest angle from pred to gt| modulo ``period`` (devkit ``yaw_diff``), in [0, pi]."""
    diff = np.mod(yaw_gt - yaw_pred + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    return np.abs(diff)


def _greedy_match(dist: np.ndarray, threshold: float) -> np.ndarray:
    """Greedy matching within one sample.

    Args:
        dist: (n_pred, n_gt) xy centre distances, rows already in global score order.
        threshold: a match needs ``distance < threshold``.

    Returns:
        (n_pred,) index of the matched GT, -1 for a false positive.
    """
    match = np.full(dist.shape[0], -1, dtype=np.int64)
    # A row whose nearest GT (taken or not) is too far can never match: skip it.
    candidates = np.nonzero(dist.min(1) < threshold)[0]
    if len(candidates) == 0:
        return match
    free = dist.copy()
    for row in candidates:
        j = int(np.argmin(free[row]))  # first of equal minima: the devkit's lowest GT index
        if free[row, j] < threshold:
            match[row] = j
            free[:, j] = np.inf
    return match


def _match_class(ev: _Evaluated, cid: int, thresholds: tuple[float, ...]):
    """Match one class at every threshold.

    Returns ``order`` (P_c,) the global processing order of the class's predictions (score
    descending, ties to the later prediction first: devkit ``sorted((v, i))[::-1]``), the
    class's prediction and GT indices into ``ev``, and per threshold a (P_c,) array of the
    matched GT (index into the class's GT) in processing order, -1 for false positives.
    """
    p_idx = np.nonzero(ev.pred_labels == cid)[0]
    g_idx = np.nonzero(ev.gt_labels == cid)[0]
    scores = ev.pred_scores[p_idx]
    order = np.lexsort((np.arange(len(p_idx)), scores))[::-1]
    rank = np.empty(len(p_idx), dtype=np.int64)
    rank[order] = np.arange(len(p_idx))
    matches = {th: np.full(len(p_idx), -1, dtype=np.int64) for th in thresholds}
    p_sample = ev.pred_sample[p_idx]
    g_sample = ev.gt_sample[g_idx]
    # Matching never crosses samples, so each sample is matched on its own, in global order.
    by_sample = np.lexsort((rank, p_sample))
    samples, starts = np.unique(p_sample[by_sample], return_index=True)
    ends = np.append(starts[1:], len(p_idx))
    for s, start, end in zip(samples.tolist(), starts.tolist(), ends.tolist()):
        local_p = by_sample[start:end]  # class-local pred indices of sample s, in rank order
        lo, hi = np.searchsorted(g_sample, [s, s + 1])
        if hi == lo:
            continue
        pxy = ev.pred_boxes[p_idx[local_p], :2]
        gxy = ev.gt_boxes[g_idx[lo:hi], :2]
        dx = pxy[:, None, 0] - gxy[None, :, 0]
        dy = pxy[:, None, 1] - gxy[None, :, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        for th in thresholds:
            m = _greedy_match(dist, th)
            hit = m >= 0
            matches[th][rank[local_p[hit]]] = lo + m[hit]
    return order, p_idx, g_idx, matches


def _curve(
    ev: _Evaluated,
    cid: int,
    order: np.ndarray,
    p_idx: np.ndarray,
    g_idx: np.ndarray,
    match: np.ndarray,
    with_errors: bool,
) -> ClassCurve:
    """devkit ``accumulate`` for one class and threshold, from the matches in processing order."""
    npos = len(g_idx)
    matched = match >= 0
    if npos == 0 or not matched.any():
        return ClassCurve.no_predictions()
    tp = np.cumsum(matched).astype(float)
    fp = np.cumsum(~matched).astype(float)
    conf = ev.pred_scores[p_idx[order]]
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NUM_RECALL_POINTS)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf_interp = np.interp(rec_interp, rec, conf, right=0)
    errors: dict[str, np.ndarray] = {}
    if with_errors:
        pred = ev.pred_boxes[p_idx[order[matched]]]
        gt = ev.gt_boxes[g_idx[match[matched]]]
        match_conf = conf[matched]
        period = np.pi if CLASSES[cid] in YAW_PERIOD_PI_CLASSES else 2 * np.pi
        size_p, size_g = pred[:, 3:6], gt[:, 3:6]
        inter = np.prod(np.minimum(size_p, size_g), axis=1)
        iou = inter / (np.prod(size_g, axis=1) + np.prod(size_p, axis=1) - inter)
        gt_attr = ev.gt_attrs[g_idx[match[matched]]]
        pred_attr = ev.pred_attrs[p_idx[order[matched]]]
        # GT without an attribute gives NaN accuracy, which the running mean skips.
        attr_err = np.where(gt_attr == NO_ATTRIBUTE, np.nan, (gt_attr != pred_attr).astype(float))
        raw = {
            "trans_err": np.sqrt(np.sum((pred[:, :2] - gt[:, :2]) ** 2, axis=1)),
            "vel_err": np.sqrt(np.sum((pred[:, 7:9] - gt[:, 7:9]) ** 2, axis=1)),  # NaN GT velocity -> NaN
            "scale_err": 1 - iou,
            "orient_err": _yaw_error(gt[:, 6], pred[:, 6], period),
            "attr_err": attr_err,
        }
        for name in TP_METRICS:
            # Interpolate the running mean on confidence (np.interp needs increasing x: reverse).
            errors[name] = np.interp(conf_interp[::-1], match_conf[::-1], _cummean(raw[name])[::-1])[::-1]
    return ClassCurve(recall=rec_interp, precision=prec, confidence=conf_interp, errors=errors)


def evaluate(
    ground_truth: Mapping[str, SampleGroundTruth],
    predictions: Mapping[str, SamplePredictions],
    config: DetectionConfig | None = None,
) -> DetectionResult:
    """The nuScenes detection metric over a set of samples.

    Args:
        ground_truth: sample token -> :class:`SampleGroundTruth` (LiDAR frame of that sample).
        predictions: sample token -> :class:`SamplePredictions`; the same tokens as
            ``ground_truth`` (use ``SamplePredictions.empty()`` for a sample without detections).
            Its insertion order is the devkit's results-file order: between predictions of
            equal score, the one later in that order (and later in its sample's arrays) is
            matched first.
        config: metric settings; the devkit's ``detection_cvpr_2019`` by default.

    Returns:
        A :class:`DetectionResult`. Classes without evaluated GT get AP 0 and TP errors 1
        (as in the devkit), and count in mAP and the TP-error means.

    Raises:
        MetricInputError: malformed input, naming the sample token and the field.
    """
    cfg = config if config is not None else DetectionConfig()
    cfg.validate()
    ev = _collect(ground_truth, predictions, cfg)
    ap: dict[str, dict[float, float]] = {}
    class_tp: dict[str, dict[str, float]] = {}
    curves: dict[tuple[str, float], ClassCurve] = {}
    num_gt: dict[str, int] = {}
    num_pred: dict[str, int] = {}
    for cid, cname in enumerate(CLASSES):
        order, p_idx, g_idx, matches = _match_class(ev, cid, cfg.dist_ths)
        num_gt[cname], num_pred[cname] = len(g_idx), len(p_idx)
        ap[cname] = {}
        for th in cfg.dist_ths:
            curve = _curve(ev, cid, order, p_idx, g_idx, matches[th], with_errors=th == cfg.dist_th_tp)
            curves[(cname, th)] = curve
            ap[cname][th] = curve.average_precision(cfg.min_recall, cfg.min_precision)
        tp_curve = curves[(cname, cfg.dist_th_tp)]
        undefined = UNDEFINED_TP_ERRORS.get(cname, frozenset())
        class_tp[cname] = {
            m: math.nan if m in undefined else tp_curve.tp_error(cfg.min_recall, m) for m in TP_METRICS
        }
    mean_ap_per_class = {c: float(np.mean([ap[c][th] for th in cfg.dist_ths])) for c in CLASSES}
    mean_ap = float(np.mean(list(mean_ap_per_class.values())))
    tp_errors = {m: _nanmean([class_tp[c][m] for c in CLASSES]) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - tp_errors[m]) for m in TP_METRICS}
    total = float(cfg.mean_ap_weight * mean_ap + np.sum(list(tp_scores.values())))
    nds = total / float(cfg.mean_ap_weight + len(tp_scores))
    return DetectionResult(
        ap=ap,
        class_tp_errors=class_tp,
        mean_ap_per_class=mean_ap_per_class,
        tp_errors=tp_errors,
        tp_scores=tp_scores,
        mean_ap=mean_ap,
        nds=nds,
        num_gt=num_gt,
        num_pred=num_pred,
        curves=curves,
    )


def _nanmean(values: list[float]) -> float:
    arr = np.asarray(values, dtype=float)
    if np.isnan(arr).all():
        return math.nan  # np.nanmean would warn; the value is the same
    return float(np.nanmean(arr))
