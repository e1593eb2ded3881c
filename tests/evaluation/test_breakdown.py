"""mAP breakdowns by distance, size and lighting, on hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contrastalign.classes import CLASS_TO_ID
from contrastalign.evaluation.breakdown import (
    BreakdownConfig,
    breakdown_metrics,
    breakdown_results,
    size_cut_points,
)
from contrastalign.evaluation.metrics import MetricInputError, SampleGroundTruth, SamplePredictions

CAR = CLASS_TO_ID["car"]
PED = CLASS_TO_ID["pedestrian"]


def box(x, y, l=4.0, w=2.0, h=1.5):
    return [x, y, 0.0, l, w, h, 0.0, 0.0, 0.0]


def gt(boxes, labels, num_pts=None):
    n = len(boxes)
    return SampleGroundTruth(
        boxes=np.array(boxes, dtype=float).reshape(-1, 9),
        labels=np.array(labels, dtype=np.int64),
        attributes=np.full(n, -1),
        num_pts=np.full(n, 5) if num_pts is None else np.array(num_pts),
        ego_xy=np.zeros(2),
    )


def pred(boxes, labels, scores=None):
    n = len(boxes)
    return SamplePredictions(
        boxes=np.array(boxes, dtype=float).reshape(-1, 9),
        scores=np.linspace(0.9, 0.5, n) if scores is None else np.array(scores, dtype=float),
        labels=np.array(labels, dtype=np.int64),
    )


def test_distance_bins():
    # Cars at 10 m (near), 25 m (middle) and 35 m (far); pedestrians only near. The middle car's
    # prediction sits at 19.5 m: a false positive in "near" and a miss in "middle".
    g = gt([box(10, 0), box(0, 25), box(35, 0), box(0, -5, 0.7, 0.7, 1.8)], [CAR, CAR, CAR, PED])
    p = pred([box(10, 0), box(0, 19.5), box(35, 0), box(0, -5, 0.7, 0.7, 1.8)], [CAR, CAR, CAR, PED],
             scores=[0.9, 0.4, 0.8, 0.7])  # fmt: skip
    out = breakdown_metrics({"s": g}, {"s": p}, {"s": False})
    res = breakdown_results({"s": g}, {"s": p}, {"s": False})
    assert res["distance"]["near"].num_gt["car"] == 1 and res["distance"]["near"].num_pred["car"] == 2
    # Near: the car is a hit at 0.9 and then a false positive at 0.4, so precision is 1 up to
    # recall 1 and 1/2 at recall 1 itself: AP = (89 * 0.9 + 0.4) / 90 / 0.9. Pedestrian: AP 1.
    car_near = (89 * 0.9 + 0.4) / 90 / 0.9
    assert out["distance"]["near"] == pytest.approx((car_near + 1.0) / 2)
    assert out["distance"]["middle"] == 0.0  # one car, missed
    assert out["distance"]["far"] == pytest.approx(1.0)
    # "zero" averages over all 10 classes, absent ones at AP 0.
    zero = breakdown_metrics(
        {"s": g}, {"s": p}, {"s": False}, breakdown_config=BreakdownConfig(absent_classes="zero")
    )
    assert zero["distance"]["near"] == pytest.approx((car_near + 1.0) / 10)
    assert zero["distance"]["far"] == pytest.approx(0.1)


def test_empty_bins_are_nan():
    g = gt([box(10, 0)], [CAR])
    out = breakdown_metrics({"s": g}, {"s": pred([box(10, 0)], [CAR])}, {"s": False})
    assert out["distance"]["near"] == pytest.approx(1.0)
    assert math.isnan(out["distance"]["middle"]) and math.isnan(out["distance"]["far"])
    assert math.isnan(out["lighting"]["night"]) and out["lighting"]["day"] == pytest.approx(1.0)
    # A car beyond its 50 m range is not evaluated: the far bin stays empty.
    g = gt([box(55, 0)], [CAR])
    assert math.isnan(
        breakdown_metrics({"s": g}, {"s": pred([box(55, 0)], [CAR])}, {"s": False})["distance"]["far"]
    )


def test_size_terciles_per_class():
    # Cars with volumes 1..9 (l = v, w = h = 1): linear terciles at 1 + 8/3 and 1 + 16/3.
    # A 0-point car of volume 100 is not evaluated and must not move the cut points.
    cars = [box(3 * i - 15, 10, float(v), 1.0, 1.0) for i, v in enumerate(range(1, 10))]
    g = gt(cars + [box(0, -20, 100.0, 1.0, 1.0)], [CAR] * 10, num_pts=[5] * 9 + [0])
    cuts = size_cut_points({"s": g})
    assert cuts["car"] == pytest.approx((1 + 8 / 3, 1 + 16 / 3))
    assert cuts["pedestrian"] is None
    # Predict the small and moderate cars exactly; miss the large ones.
    p = pred(cars[:6], [CAR] * 6)
    out = breakdown_metrics({"s": g}, {"s": p}, {"s": False})
    assert out["size"] == pytest.approx({"small": 1.0, "moderate": 1.0, "large": 0.0})


def test_predictions_are_binned_by_their_own_size():
    # Car volumes 1..9; the prediction for the volume-3 car has volume 3.8 (> 3.667): it lands in
    # "moderate" as a false positive, and the volume-3 car is missed in "small".
    cars = [box(3 * i - 15, 10, float(v), 1.0, 1.0) for i, v in enumerate(range(1, 10))]
    g = gt(cars, [CAR] * 9)
    moved = [*cars[:2], box(-9, 10, 3.8, 1.0, 1.0), *cars[3:]]
    res = breakdown_results({"s": g}, {"s": pred(moved, [CAR] * 9)}, {"s": False})
    assert res["size"]["small"].num_gt["car"] == 3 and res["size"]["small"].num_pred["car"] == 2
    assert res["size"]["moderate"].num_gt["car"] == 3 and res["size"]["moderate"].num_pred["car"] == 4
    assert res["size"]["small"].ap["car"][4.0] < 1.0 and res["size"]["large"].ap["car"][4.0] == pytest.approx(
        1.0
    )


def test_lighting_by_sample_flag():
    g = {"d1": gt([box(10, 0)], [CAR]), "d2": gt([box(0, 10)], [CAR]), "n1": gt([box(5, 5)], [CAR])}
    p = {"d1": pred([box(10, 0)], [CAR]), "d2": pred([box(0, 10)], [CAR]), "n1": SamplePredictions.empty()}
    out = breakdown_metrics(g, p, {"d1": False, "d2": False, "n1": True})
    assert out["lighting"] == pytest.approx({"day": 1.0, "night": 0.0})


def test_missing_lighting_flag_is_an_error():
    g = {"a": gt([box(10, 0)], [CAR]), "b": gt([], [])}
    p = {"a": pred([box(10, 0)], [CAR]), "b": SamplePredictions.empty()}
    with pytest.raises(MetricInputError, match="night has no lighting flag for 1 samples.*'b'"):
        breakdown_metrics(g, p, {"a": False})
