"""mAP broken down by ego distance, object size and lighting (ContrastAlign Table 5, BEVFusion).

For each bin, the ground truth *and* the predictions are filtered into the bin, and the full
nuScenes metric (:func:`contrastalign.evaluation.metrics.evaluate`) runs on what is left. A
prediction is binned by its own ego distance and lighting, as in BEVFusion's breakdown, so a
detection just across a distance edge from its object counts as a false positive in one bin and
a miss in the other. For size, a prediction by default takes the level of the object it detects:
the nearest GT of its class within ``size_match_m`` (xy centre distance); only a prediction with
no such GT is binned by its own predicted volume (``size_binning="matched_gt"``). Size levels are
narrow (terciles of one class's volumes), often narrower than a detector's size error, so
binning by the predicted volume (``size_binning="own"``) would turn most true positives into a
false positive in one bin and a miss in another.

- **distance**: xy distance of the box centre to the ego, near [0, 20) m, middle [20, 30) m,
  far [30, inf) m (the metric's class ranges still apply on top).
- **size**: box volume ``l * w * h``; per class, three equal-proportion levels cut at the
  terciles of the evaluated GT volumes of that class (``np.quantile``, linear): small
  ``v < q1``, moderate ``q1 <= v < q2``, large ``v >= q2``. Predictions of a class with no
  evaluated GT fall in no size bin.
- **lighting**: a per-sample flag; day = not night.

A bin's mAP is the mean over the classes that have evaluated GT in that bin
(``absent_classes="skip"``, the default: barrier and traffic_cone, evaluated up to 30 m only,
would otherwise put two zeros into every far-bin mAP), or the devkit's mean over all 10 classes
(``absent_classes="zero"``). A bin without any evaluated GT is NaN. NumPy only, like ``metrics``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from contrastalign.classes import CLASSES
from contrastalign.evaluation.metrics import (
    DetectionConfig,
    DetectionResult,
    MetricInputError,
    SampleGroundTruth,
    SamplePredictions,
    check_same_samples,
    evaluate,
    gt_eval_mask,
)

__all__ = [
    "BreakdownConfig",
    "bin_map",
    "breakdown_metrics",
    "breakdown_results",
    "prediction_size_levels",
    "size_cut_points",
]

SIZE_LEVELS: tuple[str, ...] = ("small", "moderate", "large")


@dataclass(frozen=True)
class BreakdownConfig:
    """Bins of the breakdown.

    Attributes:
        distance_bins: ``(name, low, high)`` ego-distance bins in metres, ``low <= d < high``.
            ContrastAlign Table 5 (after BEVFusion): Near 0-20 m, Middle 20-30 m, Far > 30 m.
        size_quantiles: the two quantiles of the per-class GT volume that cut the size levels
            (terciles: three equal-proportion levels, ContrastAlign Table 5).
        absent_classes: "skip" averages a bin's mAP over classes with GT in the bin; "zero"
            averages over all 10 classes, with AP 0 for absent ones (the devkit's mAP).
        size_binning: how a prediction gets its size level. "matched_gt": the level of the
            nearest GT of its class within ``size_match_m``, else its own volume's level;
            "own": always its own predicted volume's level.
        size_match_m: the xy centre distance (m) within which a prediction takes a GT's size
            level; 2 m is the nuScenes threshold of the TP errors (``dist_th_tp``).
    """

    distance_bins: tuple[tuple[str, float, float], ...] = (
        ("near", 0.0, 20.0),
        ("middle", 20.0, 30.0),
        ("far", 30.0, math.inf),
    )
    size_quantiles: tuple[float, float] = (1 / 3, 2 / 3)
    absent_classes: Literal["skip", "zero"] = "skip"
    size_binning: Literal["matched_gt", "own"] = "matched_gt"
    size_match_m: float = 2.0

    def validate(self) -> None:
        if self.absent_classes not in ("skip", "zero"):
            raise MetricInputError(
                f"BreakdownConfig.absent_classes must be 'skip' or 'zero', got {self.absent_classes!r}"
            )
        if self.size_binning not in ("matched_gt", "own"):
            raise MetricInputError(
                f"BreakdownConfig.size_binning must be 'matched_gt' or 'own', got {self.size_binning!r}"
            )
        if not (math.isfinite(self.size_match_m) and self.size_match_m > 0):
            raise MetricInputError(
                f"BreakdownConfig.size_match_m must be a positive distance in metres, got {self.size_match_m}"
            )
        q1, q2 = self.size_quantiles
        if not 0 < q1 < q2 < 1:
            raise MetricInputError(
                f"BreakdownConfig.size_quantiles must satisfy 0 < q1 < q2 < 1, got {self.size_quantiles}"
            )
        for name, lo, hi in self.distance_bins:
            if not lo < hi:
                raise MetricInputError(
                    f"BreakdownConfig.distance_bins: bin {name!r} needs low < high, got [{lo}, {hi})"
                )


def _volume(boxes: np.ndarray) -> np.ndarray:
    return boxes[:, 3] * boxes[:, 4] * boxes[:, 5]


def _ego_dist(boxes: np.ndarray, ego_xy: np.ndarray) -> np.ndarray:
    return np.hypot(boxes[:, 0] - ego_xy[0], boxes[:, 1] - ego_xy[1])


def size_cut_points(
    ground_truth: Mapping[str, SampleGroundTruth],
    config: DetectionConfig | None = None,
    quantiles: tuple[float, float] = (1 / 3, 2 / 3),
) -> dict[str, tuple[float, float] | None]:
    """Per-class volume cut points ``(q1, q2)`` (m^3) over the GT boxes the metric evaluates
    (in range, with points, not in a bike rack); None for a class without such GT."""
    cfg = config if config is not None else DetectionConfig()
    volumes: dict[int, list[np.ndarray]] = {c: [] for c in range(len(CLASSES))}
    for token in sorted(ground_truth):
        gt = ground_truth[token].validated(token)
        keep = gt_eval_mask(gt, cfg)
        for cid in range(len(CLASSES)):
            volumes[cid].append(_volume(gt.boxes[keep & (gt.labels == cid)]))
    cuts: dict[str, tuple[float, float] | None] = {}
    for cid, cname in enumerate(CLASSES):
        v = np.concatenate(volumes[cid]) if volumes[cid] else np.zeros(0)
        cuts[cname] = None if len(v) == 0 else tuple(float(q) for q in np.quantile(v, quantiles))
    return cuts


def _size_level(
    boxes: np.ndarray, labels: np.ndarray, cuts: Mapping[str, tuple[float, float] | None]
) -> np.ndarray:
    """(N,) level index 0/1/2, or -1 where the class has no cut points."""
    q = np.array([cuts[c] if cuts[c] is not None else (np.nan, np.nan) for c in CLASSES])[labels]  # (N, 2)
    v = _volume(boxes)
    level = np.where(v < q[:, 0], 0, np.where(v < q[:, 1], 1, 2))
    return np.where(np.isnan(q[:, 0]), -1, level)


def prediction_size_levels(
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    cuts: Mapping[str, tuple[float, float] | None],
    size_binning: Literal["matched_gt", "own"] = "matched_gt",
    size_match_m: float = 2.0,
) -> np.ndarray:
    """(P,) size level 0/1/2 of each prediction of one sample, or -1 where its class has no cut
    points.

    Args:
        pred_boxes: (P, 9) predicted boxes (x, y, z, l, w, h, yaw, vx, vy), global frame.
        pred_labels: (P,) class ids.
        gt_boxes: (G, 9) GT boxes of the same sample and frame; gt_labels: (G,) class ids.
        cuts: per-class volume cut points (:func:`size_cut_points`).
        size_binning: "matched_gt" gives a prediction the level of the nearest GT of its class
            whose xy centre lies within ``size_match_m``, and its own volume's level otherwise;
            "own" always uses its own volume.
    """
    own = _size_level(pred_boxes, pred_labels, cuts)
    if size_binning == "own" or len(pred_boxes) == 0 or len(gt_boxes) == 0:
        return own
    gt_level = _size_level(gt_boxes, gt_labels, cuts)
    d = np.hypot(
        pred_boxes[:, None, 0] - gt_boxes[None, :, 0], pred_boxes[:, None, 1] - gt_boxes[None, :, 1]
    )  # (P, G)
    d = np.where(pred_labels[:, None] == gt_labels[None, :], d, np.inf)
    nearest = np.argmin(d, axis=1)  # (P,)
    close = d[np.arange(len(pred_boxes)), nearest] <= size_match_m
    return np.where(close, gt_level[nearest], own)


def breakdown_results(
    ground_truth: Mapping[str, SampleGroundTruth],
    predictions: Mapping[str, SamplePredictions],
    night: Mapping[str, bool],
    config: DetectionConfig | None = None,
    breakdown_config: BreakdownConfig | None = None,
) -> dict[str, dict[str, DetectionResult | None]]:
    """The full metric per bin: ``{"distance": {"near": result, ...}, "size": {...},
    "lighting": {"day", "night"}}``; None where a lighting bin has no samples.

    Args:
        ground_truth, predictions: as for :func:`metrics.evaluate` (one frame per sample).
        night: sample token -> True for night samples; must cover every token.
        config: the metric settings. breakdown_config: the bins.
    """
    cfg = config if config is not None else DetectionConfig()
    bcfg = breakdown_config if breakdown_config is not None else BreakdownConfig()
    bcfg.validate()
    check_same_samples(ground_truth, predictions)
    missing = sorted(set(ground_truth) - set(night))
    if missing:
        raise MetricInputError(
            f"night has no lighting flag for {len(missing)} samples (e.g. {missing[:3]}); "
            "pass one bool per sample token (Sample.night)"
        )
    tokens = list(predictions)  # the metric's sample order (ties follow it, as in the devkit)
    gts = {t: ground_truth[t].validated(t) for t in tokens}
    preds = {t: predictions[t].validated(t, cfg) for t in tokens}

    def run(gt_masks: dict[str, np.ndarray], pred_masks: dict[str, np.ndarray]) -> DetectionResult:
        return evaluate(
            {t: gts[t].subset(gt_masks[t]) for t in tokens},
            {t: preds[t].subset(pred_masks[t]) for t in tokens},
            cfg,
        )

    out: dict[str, dict[str, DetectionResult | None]] = {"distance": {}, "size": {}, "lighting": {}}
    for name, lo, hi in bcfg.distance_bins:
        gm = {t: (lo <= (d := _ego_dist(gts[t].boxes, gts[t].ego_xy))) & (d < hi) for t in tokens}
        pm = {t: (lo <= (d := _ego_dist(p.boxes, gts[t].ego_xy))) & (d < hi) for t, p in preds.items()}
        out["distance"][name] = run(gm, pm)

    cuts = size_cut_points(gts, cfg, bcfg.size_quantiles)
    gt_level = {t: _size_level(g.boxes, g.labels, cuts) for t, g in gts.items()}
    pred_level = {
        t: prediction_size_levels(
            p.boxes, p.labels, gts[t].boxes, gts[t].labels, cuts, bcfg.size_binning, bcfg.size_match_m
        )
        for t, p in preds.items()
    }
    for li, name in enumerate(SIZE_LEVELS):
        out["size"][name] = run(
            {t: lv == li for t, lv in gt_level.items()}, {t: lv == li for t, lv in pred_level.items()}
        )

    for name, flag in (("day", False), ("night", True)):
        chosen = [t for t in tokens if bool(night[t]) == flag]
        if not chosen:
            out["lighting"][name] = None
            continue
        out["lighting"][name] = evaluate({t: gts[t] for t in chosen}, {t: preds[t] for t in chosen}, cfg)
    return out


def bin_map(result: DetectionResult | None, absent_classes: Literal["skip", "zero"] = "skip") -> float:
    """A bin's mAP: NaN without evaluated GT; otherwise the mean AP over classes with GT
    ("skip") or the devkit's mAP over all classes ("zero")."""
    if result is None or sum(result.num_gt.values()) == 0:
        return math.nan
    if absent_classes == "zero":
        return float(result.mean_ap)
    present = [result.mean_ap_per_class[c] for c in CLASSES if result.num_gt[c] > 0]
    return float(np.mean(present))


def breakdown_metrics(
    ground_truth: Mapping[str, SampleGroundTruth],
    predictions: Mapping[str, SamplePredictions],
    night: Mapping[str, bool],
    config: DetectionConfig | None = None,
    breakdown_config: BreakdownConfig | None = None,
) -> dict[str, dict[str, float]]:
    """mAP per bin: ``{"distance": {"near", "middle", "far"}, "size": {"small", "moderate",
    "large"}, "lighting": {"day", "night"}}``, NaN where a bin has no evaluated GT.

    Arguments as for :func:`breakdown_results`.
    """
    bcfg = breakdown_config if breakdown_config is not None else BreakdownConfig()
    results = breakdown_results(ground_truth, predictions, night, config, bcfg)
    return {
        group: {name: bin_map(res, bcfg.absent_classes) for name, res in bins.items()}
        for group, bins in results.items()
    }
