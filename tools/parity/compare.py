"""Parity check: ``contrastalign.evaluation.metrics`` against nuscenes-devkit 1.2.0.

Run by ``tools/parity/run.sh`` (``make parity``) inside ``.venv-devkit`` (numpy<2, no torch).
Each scenario draws random samples in the LiDAR frame, evaluates them with our metric, converts
them to the global frame (random yaw and translation per sample; ``size`` (w, l, h); quaternion
``rotation`` (w, x, y, z); global velocity) and runs the devkit's own ``add_center_dist``,
``filter_eval_boxes`` (including bike-rack filtering) and ``DetectionEval.evaluate``
(``accumulate``, ``calc_ap``, ``calc_tp``, ``DetectionMetrics``) on in-memory ``EvalBoxes``,
through a minimal stand-in for the ``NuScenes`` tables those functions read.

Every AP, TP error, mean TP error, mAP and NDS must agree within ``--tol`` (NaN == NaN), and so
must the 101-point precision, confidence and TP-error curves. Both must refuse more than 500
predictions in a sample.

When the real frames of nuscenes-mini2 are present (``--mini2``), the devkit's own ``NuScenes``
and ``load_gt_of_sample_tokens`` also run on them, against our metric in the global frame
(within ``--tol``) and in the tilted LiDAR frame (within ``--mini2-frame-tol``). With
``--results-dir``, the devkit's ``DetectionEval`` also scores the results files this library wrote
for them (``write_results.py``), against ``contrastalign-score`` (within ``--tol``).
Exits 1 on any mismatch.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")  # the devkit's evaluate module imports matplotlib

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "src"))

import numpy as np  # noqa: E402
from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.common.data_classes import EvalBoxes  # noqa: E402
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_prediction  # noqa: E402
from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES, DETECTION_NAMES, TP_METRICS  # noqa: E402
from nuscenes.eval.detection.data_classes import DetectionBox  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402

from contrastalign.classes import ATTRIBUTES, CLASSES  # noqa: E402
from contrastalign.evaluation.metrics import (  # noqa: E402
    DetectionConfig,
    MetricInputError,
    SampleGroundTruth,
    SamplePredictions,
    evaluate,
)

# Typical (l, w, h) per class, to draw plausible sizes.
SIZES = {
    "car": (4.6, 1.9, 1.7),
    "truck": (7.0, 2.5, 2.9),
    "bus": (11.0, 2.9, 3.5),
    "trailer": (12.0, 2.9, 3.9),
    "construction_vehicle": (6.4, 2.8, 3.2),
    "pedestrian": (0.7, 0.7, 1.8),
    "motorcycle": (2.1, 0.8, 1.5),
    "bicycle": (1.7, 0.6, 1.3),
    "traffic_cone": (0.4, 0.4, 1.1),
    "barrier": (0.5, 2.5, 1.0),
}
RANGE = {c: float(r) for c, r in config_factory("detection_cvpr_2019").class_range.items()}
# Attributes a GT box of each class may carry (devkit detection/utils.py, relevant attributes).
CLASS_ATTRS = {
    **{
        c: ("vehicle.moving", "vehicle.parked", "vehicle.stopped") for c in ("car", "truck", "bus", "trailer")
    },
    "construction_vehicle": ("vehicle.moving", "vehicle.parked", "vehicle.stopped"),
    "pedestrian": ("pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing"),
    "motorcycle": ("cycle.with_rider", "cycle.without_rider"),
    "bicycle": ("cycle.with_rider", "cycle.without_rider"),
    "traffic_cone": (),
    "barrier": (),
}


def mmdet3d_attribute(name: str, vx: float, vy: float) -> str:
    """mmdet3d's attribute for a prediction without one, written out as its if/else."""
    speed = math.sqrt(vx * vx + vy * vy)
    default = {
        "car": "vehicle.parked",
        "pedestrian": "pedestrian.moving",
        "trailer": "vehicle.parked",
        "truck": "vehicle.parked",
        "bus": "vehicle.moving",
        "motorcycle": "cycle.without_rider",
        "construction_vehicle": "vehicle.parked",
        "bicycle": "cycle.without_rider",
        "barrier": "",
        "traffic_cone": "",
    }
    if speed > 0.2:
        if name in ("car", "construction_vehicle", "bus", "truck", "trailer"):
            return "vehicle.moving"
        if name in ("bicycle", "motorcycle"):
            return "cycle.with_rider"
        return default[name]
    if name == "pedestrian":
        return "pedestrian.standing"
    if name == "bus":
        return "vehicle.stopped"
    return default[name]


# --------------------------------------------------------------------------- scenarios
class Scenario:
    """Knobs of one random scenario (see ``SCENARIOS``)."""

    def __init__(self, name: str, **kw):
        self.name = name
        self.samples = kw.get("samples", 24)
        self.gt_per_sample = kw.get("gt_per_sample", 18)
        self.max_dist = kw.get("max_dist", 60.0)  # GT drawn up to this ego distance
        self.p_detect = kw.get("p_detect", 0.75)
        self.centre_noise = kw.get("centre_noise", (0.05, 2.5))  # log-uniform std range (m)
        self.fp_per_sample = kw.get("fp_per_sample", 8)
        self.duplicates = kw.get("duplicates", 0.15)  # chance of a second pred near a GT
        self.p_zero_pts = kw.get("p_zero_pts", 0.12)
        self.p_nan_vel = kw.get("p_nan_vel", 0.1)
        self.p_no_attr = kw.get("p_no_attr", 0.05)
        self.p_flip = kw.get("p_flip", 0.1)  # predicted yaw off by pi
        self.p_wrong_class = kw.get("p_wrong_class", 0.05)
        self.score_levels = kw.get("score_levels")  # quantise scores: ties
        self.auto_attrs = kw.get("auto_attrs", 0.5)  # chance that a sample has no predicted attributes
        self.drop_pred_classes = kw.get("drop_pred_classes", 0)
        self.drop_gt_classes = kw.get("drop_gt_classes", 0)
        self.near_range = kw.get("near_range", False)  # put boxes just inside / outside the range
        self.bike_racks = kw.get("bike_racks", 0)
        self.perfect = kw.get("perfect", False)
        self.no_predictions = kw.get("no_predictions", False)
        # Token names that sort in the reverse of their insertion order (tie order checks).
        self.reverse_names = kw.get("reverse_names", False)


SCENARIOS = [
    Scenario("mixed"),
    Scenario("many_samples", samples=80, gt_per_sample=10, fp_per_sample=5),
    Scenario("ties", score_levels=4, duplicates=0.4),
    Scenario("all_tied", score_levels=1, duplicates=0.3),
    Scenario("range_edges", near_range=True, max_dist=55.0),
    Scenario("zero_points", p_zero_pts=0.5),
    Scenario("missing_classes", drop_pred_classes=4, drop_gt_classes=3),
    Scenario("nan_velocity", p_nan_vel=0.6, p_no_attr=0.4),
    Scenario("bike_racks", bike_racks=3),
    Scenario("perfect", perfect=True, fp_per_sample=0),
    Scenario("dense", samples=8, gt_per_sample=60, fp_per_sample=60, duplicates=0.8, centre_noise=(0.2, 1.5)),
    Scenario("no_predictions", no_predictions=True),
    Scenario("sparse", samples=30, gt_per_sample=1, fp_per_sample=1, p_detect=0.5),
    # Tied scores across samples whose tokens sort in the reverse of the mapping's order: the
    # devkit breaks the ties by the mapping's (the results file's) order, and so must we.
    Scenario("ties_unsorted", score_levels=2, duplicates=0.4, reverse_names=True, samples=16),
    Scenario(
        "ties_unsorted_3", score_levels=3, duplicates=0.2, reverse_names=True, samples=40, gt_per_sample=6
    ),
]
# Scenarios that must show that the order matters: evaluated in sorted-token order instead,
# our metric must disagree with the devkit in at least one draw (else they test nothing).
ORDER_SENSITIVE = ("ties_unsorted", "ties_unsorted_3")


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def draw_scenario(sc: Scenario, rng: np.random.Generator):
    """Random samples in their LiDAR frames plus each sample's LiDAR -> global yaw/translation."""
    tokens = [f"{sc.name}-{rng.integers(1 << 40):010x}-{i}" for i in range(sc.samples)]
    rng.shuffle(tokens)
    if sc.reverse_names:
        tokens = [f"{sc.name}-{sc.samples - i:04d}" for i in range(sc.samples)]
    pred_classes = set(CLASSES)
    gt_classes = set(CLASSES)
    for _ in range(sc.drop_pred_classes):
        pred_classes.discard(CLASSES[rng.integers(len(CLASSES))])
    for _ in range(sc.drop_gt_classes):
        gt_classes.discard(CLASSES[rng.integers(len(CLASSES))])
    samples = {}
    for tok in tokens:
        pose = (rng.uniform(-np.pi, np.pi), rng.uniform(-2000, 2000, size=2), rng.uniform(-5, 5))
        ego_xy = np.array(
            [rng.normal(0, 0.3), rng.normal(-0.9, 0.3)]
        )  # LIDAR_TOP sits ahead of the ego origin
        gt_boxes, gt_labels, gt_attrs, gt_pts = [], [], [], []
        n_gt = rng.poisson(sc.gt_per_sample)
        racks = []
        for _ in range(sc.bike_racks):
            centre = ego_xy + rng.uniform(-25, 25, size=2)
            racks.append(
                [*centre, rng.uniform(-1, 1), rng.uniform(3, 8), rng.uniform(1.5, 3), 2.0, rng.uniform(-3, 3)]
            )
        for _ in range(n_gt):
            cname = CLASSES[rng.integers(len(CLASSES))]
            if cname not in gt_classes:
                continue
            if racks and cname in ("bicycle", "motorcycle") and rng.random() < 0.5:
                r = racks[rng.integers(len(racks))]
                local = np.array([rng.uniform(-0.6, 0.6) * r[3], rng.uniform(-0.6, 0.6) * r[4]])
                xy = np.array(r[:2]) + _rot(r[6]) @ local
                z = r[2] + rng.uniform(-0.5, 0.5)
            else:
                if sc.near_range and rng.random() < 0.6:
                    d = RANGE[cname] + rng.choice([-1, 1]) * rng.uniform(1e-5, 0.3)
                else:
                    d = rng.uniform(0.5, sc.max_dist)
                a = rng.uniform(-np.pi, np.pi)
                xy = ego_xy + d * np.array([math.cos(a), math.sin(a)])
                z = rng.uniform(-2, 1)
            lwh = np.array(SIZES[cname]) * rng.uniform(0.7, 1.3, size=3)
            yaw = rng.uniform(-4, 4)
            vel = rng.normal(0, 3, size=2) if rng.random() < 0.6 else rng.normal(0, 0.1, size=2)
            if rng.random() < sc.p_nan_vel:
                vel = np.array([np.nan, np.nan])
            gt_boxes.append([*xy, z, *lwh, yaw, *vel])
            gt_labels.append(CLASSES.index(cname))
            opts = CLASS_ATTRS[cname]
            if not opts or rng.random() < sc.p_no_attr:
                gt_attrs.append(-1)
            else:
                gt_attrs.append(ATTRIBUTES.index(opts[rng.integers(len(opts))]))
            gt_pts.append(0 if rng.random() < sc.p_zero_pts else int(rng.integers(1, 400)))
        gt = SampleGroundTruth(
            boxes=np.array(gt_boxes).reshape(-1, 9),
            labels=np.array(gt_labels, dtype=np.int64),
            attributes=np.array(gt_attrs, dtype=np.int64),
            num_pts=np.array(gt_pts, dtype=np.int64),
            ego_xy=ego_xy,
            bike_racks=np.array(racks).reshape(-1, 7),
        )
        preds, pred_labels = [], []
        if not sc.no_predictions:
            for box, label in zip(gt_boxes, gt_labels):
                copies = 1 + int(rng.random() < sc.duplicates)
                for _ in range(copies):
                    if not sc.perfect and rng.random() > sc.p_detect:
                        continue
                    b = np.array(box, dtype=float)
                    b[7:9] = np.nan_to_num(b[7:9])  # predictions always have a velocity
                    lab = label
                    if not sc.perfect:
                        sigma = math.exp(rng.uniform(*np.log(sc.centre_noise)))
                        b[:2] += rng.normal(0, sigma, size=2)
                        b[2] += rng.normal(0, 0.2)
                        b[3:6] *= rng.uniform(0.8, 1.25, size=3)
                        b[6] += rng.normal(0, 0.3) + (np.pi if rng.random() < sc.p_flip else 0.0)
                        b[7:9] += rng.normal(0, 0.5, size=2)
                        if rng.random() < sc.p_wrong_class:
                            lab = int(rng.integers(len(CLASSES)))
                    preds.append(b)
                    pred_labels.append(lab)
            for _ in range(rng.poisson(sc.fp_per_sample)):
                cname = CLASSES[rng.integers(len(CLASSES))]
                d, a = rng.uniform(0, 58), rng.uniform(-np.pi, np.pi)
                xy = ego_xy + d * np.array([math.cos(a), math.sin(a)])
                lwh = np.array(SIZES[cname]) * rng.uniform(0.7, 1.3, size=3)
                preds.append(
                    np.array([*xy, rng.uniform(-2, 1), *lwh, rng.uniform(-4, 4), *rng.normal(0, 2, 2)])
                )
                pred_labels.append(CLASSES.index(cname))
        keep = [i for i, lab in enumerate(pred_labels) if CLASSES[lab] in pred_classes]
        order = rng.permutation(len(keep))
        keep = [keep[i] for i in order]
        boxes = np.array([preds[i] for i in keep]).reshape(-1, 9)
        labels = np.array([pred_labels[i] for i in keep], dtype=np.int64)
        if sc.perfect:
            scores = rng.uniform(0.05, 1.0, size=len(keep))
        else:
            scores = rng.uniform(0.0, 1.0, size=len(keep))
        if sc.score_levels:
            scores = np.ceil(scores * sc.score_levels) / sc.score_levels
        if rng.random() < sc.auto_attrs:
            attrs = None
        else:
            attrs = np.full(len(keep), -1, dtype=np.int64)
            for i, lab in enumerate(labels):
                opts = CLASS_ATTRS[CLASSES[lab]]
                if opts and rng.random() < 0.95:
                    attrs[i] = ATTRIBUTES.index(opts[rng.integers(len(opts))])
        pred = SamplePredictions(boxes=boxes, scores=scores, labels=labels, attributes=attrs)
        samples[tok] = (gt, pred, pose)
    return samples


# --------------------------------------------------------------------------- devkit side
class TinyNuScenes:
    """The few ``NuScenes.get`` tables that ``add_center_dist`` and ``filter_eval_boxes`` read."""

    def __init__(self):
        self.tables: dict[str, dict[str, dict]] = {
            "sample": {},
            "sample_data": {},
            "ego_pose": {},
            "sample_annotation": {},
        }

    def get(self, table: str, token: str) -> dict:
        return self.tables[table][token]


def _to_global(pose, xy: np.ndarray, z: float, yaw: float):
    theta, t_xy, t_z = pose
    g = _rot(theta) @ xy + t_xy
    a = yaw + theta
    quat = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
    return (float(g[0]), float(g[1]), float(z + t_z)), quat


def to_devkit(samples) -> tuple[EvalBoxes, EvalBoxes, TinyNuScenes]:
    nusc = TinyNuScenes()
    gt_eb, pred_eb = EvalBoxes(), EvalBoxes()
    # Insertion order, as a results file lists them: both sides take samples in that order.
    for tok in samples:
        gt, pred, pose = samples[tok]
        theta = pose[0]
        ego_t, _ = _to_global(pose, gt.ego_xy, 0.0, 0.0)
        rack_tokens = []
        for r, rack in enumerate(gt.bike_racks):
            t, q = _to_global(pose, rack[:2], rack[2], rack[6])
            ann = f"{tok}-rack{r}"
            nusc.tables["sample_annotation"][ann] = {
                "category_name": "static_object.bicycle_rack",
                "translation": list(t),
                "size": [float(rack[4]), float(rack[3]), float(rack[5])],
                "rotation": list(q),
            }
            rack_tokens.append(ann)
        nusc.tables["sample"][tok] = {"data": {"LIDAR_TOP": f"{tok}-sd"}, "anns": rack_tokens}
        nusc.tables["sample_data"][f"{tok}-sd"] = {"ego_pose_token": f"{tok}-ep"}
        nusc.tables["ego_pose"][f"{tok}-ep"] = {"translation": list(ego_t)}

        boxes = []
        for b, lab, attr, pts in zip(gt.boxes, gt.labels, gt.attributes, gt.num_pts):
            t, q = _to_global(pose, b[:2], b[2], b[6])
            v = _rot(theta) @ b[7:9]
            boxes.append(
                DetectionBox(
                    sample_token=tok,
                    translation=t,
                    size=(float(b[4]), float(b[3]), float(b[5])),
                    rotation=q,
                    velocity=(float(v[0]), float(v[1])),
                    num_pts=int(pts),
                    detection_name=CLASSES[int(lab)],
                    detection_score=-1.0,
                    attribute_name="" if attr < 0 else ATTRIBUTES[int(attr)],
                )
            )
        gt_eb.add_boxes(tok, boxes)
        boxes = []
        for i, (b, lab, score) in enumerate(zip(pred.boxes, pred.labels, pred.scores)):
            name = CLASSES[int(lab)]
            t, q = _to_global(pose, b[:2], b[2], b[6])
            v = _rot(theta) @ b[7:9]
            if pred.attributes is None:
                attr_name = mmdet3d_attribute(name, float(b[7]), float(b[8]))
            else:
                attr_name = "" if pred.attributes[i] < 0 else ATTRIBUTES[int(pred.attributes[i])]
            boxes.append(
                DetectionBox(
                    sample_token=tok,
                    translation=t,
                    size=(float(b[4]), float(b[3]), float(b[5])),
                    rotation=q,
                    velocity=(float(v[0]), float(v[1])),
                    detection_name=name,
                    detection_score=float(score),
                    attribute_name=attr_name,
                )
            )
        pred_eb.add_boxes(tok, boxes)
    return gt_eb, pred_eb, nusc


def devkit_evaluate(samples):
    cfg = config_factory("detection_cvpr_2019")
    gt_eb, pred_eb, nusc = to_devkit(samples)
    gt_eb = add_center_dist(nusc, gt_eb)
    pred_eb = add_center_dist(nusc, pred_eb)
    # filter_eval_boxes needs at least one box to learn the box type; nothing to filter otherwise.
    if pred_eb.all:
        pred_eb = filter_eval_boxes(nusc, pred_eb, cfg.class_range)
    if gt_eb.all:
        gt_eb = filter_eval_boxes(nusc, gt_eb, cfg.class_range)
    ev = DetectionEval.__new__(DetectionEval)  # the constructor reads files; evaluate() needs only these
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gt_eb, pred_eb, False
    return ev.evaluate()


# --------------------------------------------------------------------------- comparison
def _same(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol


def compare(samples, tol: float, ours=None, devkit=None) -> tuple[list[str], int]:
    if ours is None:
        ours = evaluate({t: s[0] for t, s in samples.items()}, {t: s[1] for t, s in samples.items()})
    metrics, md_list = devkit if devkit is not None else devkit_evaluate(samples)
    cfg = metrics.cfg
    bad: list[str] = []
    checked = 0

    def check(key: str, a: float, b: float) -> None:
        nonlocal checked
        checked += 1
        if not _same(float(a), float(b), tol):
            bad.append(f"{key}: ours {a!r} devkit {b!r}")

    for c in DETECTION_NAMES:
        for th in cfg.dist_ths:
            check(f"AP[{c}@{th}]", ours.ap[c][th], metrics.get_label_ap(c, th))
            md = md_list[(c, th)]
            curve = ours.curves[(c, th)]
            for field in ("precision", "confidence"):
                diff = np.abs(getattr(curve, field) - getattr(md, field))
                check(f"{field}[{c}@{th}] max|diff|", float(diff.max()), 0.0)
        md = md_list[(c, cfg.dist_th_tp)]
        curve = ours.curves[(c, cfg.dist_th_tp)]
        for m in TP_METRICS:
            check(f"TP[{c}.{m}]", ours.class_tp_errors[c][m], metrics.get_label_tp(c, m))
            a, b = curve.errors[m], getattr(md, m)
            check(
                f"{m} curve[{c}] max|diff|",
                float(np.nanmax(np.abs(a - b))) if np.isfinite(a).any() else 0.0,
                0.0,
            )
            check(f"{m} curve[{c}] NaN pattern", float(np.sum(np.isnan(a) != np.isnan(b))), 0.0)
    for m, v in metrics.tp_errors.items():
        check(f"mean {m}", ours.tp_errors[m], v)
    check("mAP", ours.mean_ap, metrics.mean_ap)
    check("NDS", ours.nds, metrics.nd_score)
    return bad, checked


def check_box_limit() -> list[str]:
    """Both refuse a sample with more than 500 predictions and accept exactly 500."""
    bad = []
    box = {
        "sample_token": "s",
        "translation": [1.0, 2.0, 0.0],
        "size": [1.0, 2.0, 1.0],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": "car",
        "detection_score": 0.5,
        "attribute_name": "",
    }
    gt = SampleGroundTruth(np.zeros((0, 9)), [], [], [], [0.0, 0.0])
    for n, should_fail in ((500, False), (501, True)):
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "results.json"
            path.write_text(json.dumps({"results": {"s": [box] * n}, "meta": {}}))
            try:
                load_prediction(str(path), 500, DetectionBox)
                devkit_failed = False
            except AssertionError:
                devkit_failed = True
        pred = SamplePredictions(
            np.tile([[1.0, 2.0, 0.0, 2.0, 1.0, 1.0, 0.0, 0.0, 0.0]], (n, 1)), [0.5] * n, [0] * n
        )
        try:
            evaluate({"s": gt}, {"s": pred}, DetectionConfig())
            ours_failed = False
        except MetricInputError:
            ours_failed = True
        if devkit_failed != should_fail or ours_failed != should_fail:
            bad.append(
                f"box limit, {n} predictions: devkit refused={devkit_failed}, ours refused={ours_failed}"
            )
    return bad


def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _qmul(a, b) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _qz(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rigid(record: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _quat_matrix(record["rotation"])
    T[:3, 3] = record["translation"]
    return T


def _global_to_frame(g2f: np.ndarray, translation, size_wlh, rotation, velocity) -> list[float]:
    """A global-frame nuScenes box -> (x, y, z, l, w, h, yaw, vx, vy) in the frame ``g2f``
    maps to (identity: the global frame itself, with the devkit's yaw of the heading)."""
    c = g2f[:3, :3] @ np.asarray(translation, dtype=float) + g2f[:3, 3]
    R = g2f[:3, :3] @ _quat_matrix(rotation)
    v = g2f[:3, :3] @ np.array([velocity[0], velocity[1], 0.0])
    w, l, h = size_wlh
    return [*c, l, w, h, math.atan2(R[1, 0], R[0, 0]), v[0], v[1]]


def _mini2_inputs(nusc, rng):
    """Per sample: the raw annotations and noisy predictions (global frame), and the frames."""
    from contrastalign.classes import CATEGORY_TO_CLASS

    out = {}
    for tok in sorted(s["token"] for s in nusc.sample):
        sample = nusc.get("sample", tok)
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        cs, ep = (
            nusc.get("calibrated_sensor", sd["calibrated_sensor_token"]),
            nusc.get("ego_pose", sd["ego_pose_token"]),
        )
        lidar2ego, ego2global = _rigid(cs), _rigid(ep)
        gts, racks, preds = [], [], []
        for ann_token in sample["anns"]:
            ann = nusc.get("sample_annotation", ann_token)
            box = (ann["translation"], ann["size"], ann["rotation"])
            if ann["category_name"] == "static_object.bicycle_rack":
                racks.append(box)
            cname = CATEGORY_TO_CLASS.get(ann["category_name"])
            if cname is None:
                continue
            names = [nusc.get("attribute", a)["name"] for a in ann["attribute_tokens"]]
            attr = ATTRIBUTES.index(names[0]) if names else -1
            vel = nusc.box_velocity(ann_token)[:2]
            gts.append((*box, vel, CLASSES.index(cname), attr, ann["num_lidar_pts"] + ann["num_radar_pts"]))
            g2l = np.linalg.inv(ego2global @ lidar2ego)
            for _ in range(1 + int(rng.random() < 0.2)):  # most objects detected, some twice
                if rng.random() < 0.2:
                    continue
                # A detection as a model outputs it: a 9-number box in the LiDAR frame.
                b = np.array(_global_to_frame(g2l, *box, (0.0, 0.0)))
                b[:2] += rng.normal(0, rng.uniform(0.05, 1.5), 2)
                b[3:6] *= rng.uniform(0.85, 1.15, 3)
                b[6] += rng.normal(0, 0.3)
                b[7:9] = rng.normal(0, 1.5, 2)
                lab = CLASSES.index(cname) if rng.random() > 0.05 else int(rng.integers(len(CLASSES)))
                opts = CLASS_ATTRS[CLASSES[lab]]
                pattr = ATTRIBUTES.index(opts[rng.integers(len(opts))]) if opts else -1
                preds.append((b, lab, pattr, float(rng.uniform(0.01, 1.0))))
        q_l2g = _qmul(ep["rotation"], cs["rotation"])
        out[tok] = (lidar2ego, ego2global, q_l2g, gts, racks, preds)
    return out


def _mini2_ours(inputs, frame: str):
    """Our metric's inputs for one of three frames:

    - "lidar": GT and predictions in the LiDAR frame (as the model sees them);
    - "lidar->global": both mapped from there with ``SampleGroundTruth.transformed`` and
      ``SamplePredictions.transformed`` (``from_sample(frame="global")``);
    - "global": GT straight from the annotation table in the global frame (the devkit's
      quaternion yaw), predictions mapped with ``SamplePredictions.transformed``.
    """
    gt, pr = {}, {}
    for tok, (lidar2ego, ego2global, _, gts, racks, preds) in inputs.items():
        lidar2global = ego2global @ lidar2ego
        g2f = np.linalg.inv(lidar2global) if frame != "global" else np.eye(4)
        g = SampleGroundTruth(
            boxes=np.array([_global_to_frame(g2f, t, s, q, v) for t, s, q, v, *_ in gts]).reshape(-1, 9),
            labels=np.array([g[4] for g in gts], dtype=np.int64),
            attributes=np.array([g[5] for g in gts], dtype=np.int64),
            num_pts=np.array([g[6] for g in gts], dtype=np.int64),
            ego_xy=np.linalg.inv(lidar2ego)[:2, 3] if frame != "global" else ego2global[:2, 3],
            bike_racks=np.array([_global_to_frame(g2f, t, s, q, (0, 0))[:7] for t, s, q in racks]).reshape(
                -1, 7
            ),
        )
        p = SamplePredictions(
            boxes=np.array([b for b, *_ in preds]).reshape(-1, 9),
            scores=np.array([p[3] for p in preds]),
            labels=np.array([p[1] for p in preds], dtype=np.int64),
            attributes=np.array([p[2] for p in preds], dtype=np.int64),
        )
        if frame == "lidar->global":
            g = g.transformed(lidar2global, ego_xy=ego2global[:2, 3])
        if frame != "lidar":
            p = p.transformed(lidar2global)
        gt[tok], pr[tok] = g, p
    return gt, pr


def mini2_check(root: Path, seed: int = 0):
    """Real nuScenes frames: the devkit's own ``NuScenes``, ``load_gt_of_sample_tokens``,
    ``add_center_dist`` and ``filter_eval_boxes`` on nuscenes-mini2, against our metric fed
    from the raw tables in the LiDAR frame, and mapped from it to the global frame (the
    devkit's). Predictions are noisy copies of the GT. Returns, per frame, the
    (name, ours, devkit) pairs."""
    from nuscenes import NuScenes
    from nuscenes.eval.common.loaders import load_gt_of_sample_tokens

    nusc = NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)
    inputs = _mini2_inputs(nusc, np.random.default_rng(seed))
    cfg = config_factory("detection_cvpr_2019")
    with contextlib.redirect_stderr(io.StringIO()):  # its progress bar ignores verbose=False
        gt_eb = load_gt_of_sample_tokens(nusc, sorted(inputs), DetectionBox, verbose=False)
    pred_eb = EvalBoxes()
    for tok, (lidar2ego, ego2global, q_l2g, _, _, preds) in inputs.items():
        L2G = ego2global @ lidar2ego
        boxes = []
        for b, lab, attr, score in preds:
            # mmdet3d's conversion of a LiDAR-frame detection to a nuScenes result.
            t = L2G[:3, :3] @ b[:3] + L2G[:3, 3]
            v = L2G[:3, :3] @ [b[7], b[8], 0.0]
            boxes.append(
                DetectionBox(
                    sample_token=tok,
                    translation=tuple(float(x) for x in t),
                    size=(float(b[4]), float(b[3]), float(b[5])),
                    rotation=tuple(float(x) for x in _qmul(q_l2g, _qz(b[6]))),
                    velocity=(float(v[0]), float(v[1])),
                    detection_name=CLASSES[lab],
                    detection_score=score,
                    attribute_name="" if attr < 0 else ATTRIBUTES[attr],
                )
            )
        pred_eb.add_boxes(tok, boxes)
    gt_eb = filter_eval_boxes(nusc, add_center_dist(nusc, gt_eb), cfg.class_range)
    pred_eb = filter_eval_boxes(nusc, add_center_dist(nusc, pred_eb), cfg.class_range)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gt_eb, pred_eb, False
    metrics, _ = ev.evaluate()
    out = {}
    for frame in ("global", "lidar->global", "lidar"):
        ours = evaluate(*_mini2_ours(inputs, frame))
        pairs = [
            (f"AP[{c}@{th}]", ours.ap[c][th], metrics.get_label_ap(c, th))
            for c in CLASSES
            for th in cfg.dist_ths
        ]
        pairs += [
            (f"TP[{c}.{m}]", ours.class_tp_errors[c][m], metrics.get_label_tp(c, m))
            for c in CLASSES
            for m in TP_METRICS
        ]
        pairs += [(f"mean {m}", ours.tp_errors[m], v) for m, v in metrics.tp_errors.items()]
        pairs += [("mAP", ours.mean_ap, metrics.mean_ap), ("NDS", ours.nds, metrics.nd_score)]
        pairs += [
            (f"num GT {c}", ours.num_gt[c], sum(b.detection_name == c for b in gt_eb.all)) for c in CLASSES
        ]
        out[frame] = pairs
    return out


def results_file_check(results_dir: Path, root: Path) -> dict[str, list]:
    """The devkit's own ``DetectionEval`` (constructor included: ``load_prediction``,
    ``load_gt``, ``add_center_dist``, ``filter_eval_boxes``) on each results file that
    ``write_results.py`` wrote with this library, against ``contrastalign-score``'s metrics.json of
    the same file. Returns, per file, the (name, ours, devkit) pairs.

    No official split holds both frames of nuscenes-mini2 (scene-0061 is in mini_train, the other
    comes from v1.0-trainval), so the devkit's split table is told that mini_train also holds
    the scenes present; nothing else of the devkit is touched."""
    import nuscenes.eval.common.loaders as loaders
    from nuscenes import NuScenes
    from nuscenes.utils.splits import create_splits_scenes

    nusc = NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)
    present = [sc["name"] for sc in nusc.scene]

    def splits(verbose: bool = False):
        out = create_splits_scenes(verbose)
        out["mini_train"] = sorted(set(out["mini_train"]) | set(present))
        return out

    loaders.create_splits_scenes = splits
    cfg = config_factory("detection_cvpr_2019")
    out = {}
    for path in sorted(results_dir.glob("*.json")):
        if path.name.endswith(".metrics.json"):
            continue
        ours = json.loads(path.with_name(f"{path.stem}.metrics.json").read_text())["clean"]
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
            ev = DetectionEval(nusc, cfg, str(path), "mini_train", output_dir=tmp, verbose=False)
            metrics, _ = ev.evaluate()
        abbrev = {
            "trans_err": "ATE",
            "scale_err": "ASE",
            "orient_err": "AOE",
            "vel_err": "AVE",
            "attr_err": "AAE",
        }
        pairs = [("mAP", ours["mAP"], metrics.mean_ap), ("NDS", ours["NDS"], metrics.nd_score)]
        for c in CLASSES:
            pairs.append((f"AP[{c}]", ours["per_class"][c]["AP"], metrics.mean_dist_aps[c]))
            pairs += [
                (f"AP[{c}@{th}]", ours["ap_by_threshold"][str(float(th))][c], metrics.get_label_ap(c, th))
                for th in cfg.dist_ths
            ]
            pairs += [
                (f"TP[{c}.{m}]", ours["per_class"][c][a], metrics.get_label_tp(c, m))
                for m, a in abbrev.items()
            ]
            pairs.append(
                (
                    f"num GT {c}",
                    ours["per_class"][c]["num_gt"],
                    sum(b.detection_name == c for b in ev.gt_boxes.all),
                )
            )
            pairs.append(
                (
                    f"num pred {c}",
                    ours["per_class"][c]["num_pred"],
                    sum(b.detection_name == c for b in ev.pred_boxes.all),
                )
            )
        pairs += [(f"mean {m}", ours["tp_errors"][a], metrics.tp_errors[m]) for m, a in abbrev.items()]
        ties = sum(
            1
            for c in CLASSES
            for scores in [[b.detection_score for b in ev.pred_boxes.all if b.detection_name == c]]
            if len(scores) != len(set(scores))
        )
        out[path.name] = (pairs, len(ev.pred_boxes.sample_tokens), len(ev.pred_boxes.all), ties)
    return out


def _max_diff(pairs) -> float:
    return max(
        (abs(float(a) - float(b)) for _, a, b in pairs if not (math.isnan(a) or math.isnan(b))), default=0.0
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=6, help="random draws per scenario")
    parser.add_argument("--tol", type=float, default=1e-9)
    parser.add_argument(
        "--mini2",
        type=Path,
        default=Path(
            os.environ.get("CONTRASTALIGN_NUSC_MINI2", REPO.parent / "shared" / "data" / "nuscenes-mini2")
        ),
        help="real nuScenes frames for the real-data check (skipped when absent)",
    )
    parser.add_argument(
        "--mini2-roundtrip-tol",
        type=float,
        default=1e-9,
        help="tolerance with the GT mapped LiDAR -> global by SampleGroundTruth.transformed: exact for "
        "boxes level in the LiDAR frame, as nuscenes-mini2's are",
    )
    parser.add_argument(
        "--mini2-frame-tol",
        type=float,
        default=5e-3,
        help="bound on the real-data differences when our metric runs in (or from) nuScenes' LiDAR frame, "
        "which is tilted 1-2 degrees against the global xy plane; the global-frame check uses --tol",
    )
    parser.add_argument(
        "--results-dir",
        type=Path,
        default=None,
        help="results files written by tools/parity/write_results.py (with their contrastalign-score "
        "metrics) for the devkit's DetectionEval to score",
    )
    args = parser.parse_args()
    assert len(DETECTION_NAMES) == len(CLASSES) and tuple(DETECTION_NAMES) == CLASSES, "class order differs"
    assert tuple(ATTRIBUTE_NAMES) == ATTRIBUTES, "attribute names differ from the devkit's"

    t0 = time.perf_counter()
    failures, total_checks, runs = [], 0, 0
    for si, sc in enumerate(SCENARIOS):
        worst = []
        sensitive = 0
        for seed in range(args.seeds):
            rng = np.random.default_rng([si, seed])
            samples = draw_scenario(sc, rng)
            devkit = devkit_evaluate(samples)
            bad, n = compare(samples, args.tol, devkit=devkit)
            total_checks += n
            runs += 1
            worst += [f"  [{sc.name} seed={seed}] {b}" for b in bad]
            if sc.name in ORDER_SENSITIVE:
                in_sorted = {t: samples[t] for t in sorted(samples)}
                ours_sorted = evaluate(
                    {t: s[0] for t, s in in_sorted.items()}, {t: s[1] for t, s in in_sorted.items()}
                )
                sensitive += bool(compare(samples, args.tol, ours=ours_sorted, devkit=devkit)[0])
        if sc.name in ORDER_SENSITIVE and sensitive == 0:
            worst.append(
                f"  [{sc.name}] no draw depends on the sample order: the scenario does not test the tie rule"
            )
        n_gt = sum(len(s[0].boxes) for s in samples.values())
        n_pred = sum(len(s[1].boxes) for s in samples.values())
        status = "ok" if not worst else f"{len(worst)} MISMATCHES"
        print(
            f"{sc.name:16s} {args.seeds} draws (last: {len(samples)} samples, {n_gt} GT, {n_pred} pred): {status}"
        )
        if sc.name in ORDER_SENSITIVE:
            print(
                f"{'':16s} taken in sorted token order instead, ours differs from the devkit in "
                f"{sensitive}/{args.seeds} draws"
            )
        failures += worst
    limit_bad = check_box_limit()
    print(f"{'box_limit':16s} 500 accepted, 501 refused by both: {'ok' if not limit_bad else 'MISMATCH'}")
    failures += limit_bad
    if (args.mini2 / "v1.0-mini").is_dir():
        by_frame = mini2_check(args.mini2)
        tols = {"global": args.tol, "lidar->global": args.mini2_roundtrip_tol, "lidar": args.mini2_frame_tol}
        for frame, tol in tols.items():
            pairs = by_frame[frame]
            bad = [
                f"  [mini2, {frame} frame] {k}: ours {a!r} devkit {b!r}"
                for k, a, b in pairs
                if not _same(a, b, tol)
            ]
            total_checks += len(pairs)
            status = "ok" if not bad else f"{len(bad)} MISMATCHES"
            print(
                f"{'nuscenes-mini2':16s} ours in the {frame + ' frame:':20s} {len(pairs)} values, "
                f"max |diff| {_max_diff(pairs):.1e} (tol {tol:g}): {status}"
            )
            failures += bad
        if args.results_dir is not None:
            files = results_file_check(args.results_dir, args.mini2)
            if not files:
                failures.append(f"  [results files] none found in {args.results_dir}")
            for name, (pairs, n_samples, n_boxes, ties) in files.items():
                bad = [
                    f"  [results file {name}] {k}: contrastalign-score {a!r} devkit DetectionEval {b!r}"
                    for k, a, b in pairs
                    if not _same(float(a), float(b), args.tol)
                ]
                total_checks += len(pairs)
                status = "ok" if not bad else f"{len(bad)} MISMATCHES"
                print(
                    f"{'results file':16s} {name}: {n_samples} samples, {n_boxes} boxes, {ties} classes with tied "
                    f"scores; DetectionEval vs contrastalign-score, {len(pairs)} values, max |diff| "
                    f"{_max_diff(pairs):.1e} (tol {args.tol:g}): {status}"
                )
                failures += bad
    else:
        print(
            f"{'nuscenes-mini2':16s} skipped: no real frames at {args.mini2} (set CONTRASTALIGN_NUSC_MINI2)"
        )
    dt = time.perf_counter() - t0
    print(f"{runs} scenario draws, {total_checks} values compared at tol {args.tol:g} in {dt:.1f} s")
    if failures:
        print(f"PARITY FAILED: {len(failures)} mismatches", file=sys.stderr)
        for line in failures[:40]:
            print(line, file=sys.stderr)
        return 1
    print("PARITY OK: contrastalign.evaluation.metrics == nuscenes-devkit 1.2.0")
    return 0


if __name__ == "__main__":
    sys.exit(main())
