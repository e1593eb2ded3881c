"""mAP breakdowns by distance, size and lighting, on hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.classes import CLASS_TO_ID
from contrastalign.evaluation.breakdown import (
    BreakdownConfig,
    breakdown_metrics,
    breakdown_results,
    prediction_size_levels,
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


def test_predictions_take_the_size_level_of_the_object_they_detect():
    # Car volumes 1..9; the prediction for the volume-3 car has volume 3.8 (> 3.667, "moderate"
    # by its own size) but sits on that car: by default it is binned with it, a hit in "small".
    cars = [box(3 * i - 15, 10, float(v), 1.0, 1.0) for i, v in enumerate(range(1, 10))]
    g = gt(cars, [CAR] * 9)
    moved = [*cars[:2], box(-9, 10, 3.8, 1.0, 1.0), *cars[3:]]
    res = breakdown_results({"s": g}, {"s": pred(moved, [CAR] * 9)}, {"s": False})
    for name in ("small", "moderate", "large"):
        assert res["size"][name].num_gt["car"] == 3 and res["size"][name].num_pred["car"] == 3
    assert breakdown_metrics({"s": g}, {"s": pred(moved, [CAR] * 9)}, {"s": False})["size"] == pytest.approx(
        {"small": 1.0, "moderate": 1.0, "large": 1.0}
    )
    # 2.5 m away from every car (beyond size_match_m = 2 m), it falls back to its own size.
    far = [*cars[:2], box(-9, 12.5, 3.8, 1.0, 1.0), *cars[3:]]
    res = breakdown_results({"s": g}, {"s": pred(far, [CAR] * 9)}, {"s": False})
    assert res["size"]["small"].num_pred["car"] == 2 and res["size"]["moderate"].num_pred["car"] == 4
    # A prediction of another class never takes a car's level. With one pedestrian 31 m away
    # (both pedestrian cut points at its volume 0.882), a pedestrian predicted on the volume-3
    # car ("small", level 0) keeps its own level: volume 0.882 is not below either cut, "large".
    gp = gt([*cars, box(0, -20, 0.7, 0.7, 1.8)], [CAR] * 9 + [PED])
    levels = prediction_size_levels(
        np.array([box(-9, 10, 0.7, 0.7, 1.8)]),
        np.array([PED]),
        gp.boxes,
        gp.labels,
        size_cut_points({"s": gp}),
    )
    assert levels.tolist() == [2]
    # Without an evaluated pedestrian the class has no cut points: no size bin at all.
    levels = prediction_size_levels(
        np.array([box(-9, 10, 0.7, 0.7, 1.8)]), np.array([PED]), g.boxes, g.labels, size_cut_points({"s": g})
    )
    assert levels.tolist() == [-1]


def test_predictions_binned_by_their_own_size_on_request():
    # size_binning="own": the volume-3.8 prediction lands in "moderate" as a false positive, and
    # the volume-3 car is missed in "small".
    cars = [box(3 * i - 15, 10, float(v), 1.0, 1.0) for i, v in enumerate(range(1, 10))]
    g = gt(cars, [CAR] * 9)
    moved = [*cars[:2], box(-9, 10, 3.8, 1.0, 1.0), *cars[3:]]
    res = breakdown_results(
        {"s": g},
        {"s": pred(moved, [CAR] * 9)},
        {"s": False},
        breakdown_config=BreakdownConfig(size_binning="own"),
    )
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


def test_bad_size_binning_is_an_error():
    g = {"s": gt([box(10, 0)], [CAR])}
    p = {"s": pred([box(10, 0)], [CAR])}
    with pytest.raises(MetricInputError, match="size_binning must be 'matched_gt' or 'own'"):
        breakdown_metrics(g, p, {"s": False}, breakdown_config=BreakdownConfig(size_binning="nearest"))
    with pytest.raises(MetricInputError, match="size_match_m must be a positive distance"):
        breakdown_metrics(g, p, {"s": False}, breakdown_config=BreakdownConfig(size_match_m=0.0))


def _brute_force_levels(pb, pl, gb, gl, cuts, match_m):
    """One prediction at a time, in plain Python: the reference for prediction_size_levels."""
    from contrastalign.classes import CLASSES

    def level(b, label):
        c = cuts[CLASSES[label]]
        if c is None:
            return -1
        v = b[3] * b[4] * b[5]
        return 0 if v < c[0] else (1 if v < c[1] else 2)

    out = []
    for b, label in zip(pb, pl):
        best, best_d = None, math.inf
        for g, glabel in zip(gb, gl):
            d = math.hypot(b[0] - g[0], b[1] - g[1])
            if glabel == label and d < best_d:
                best, best_d = (g, glabel), d
        out.append(level(*best) if best is not None and best_d <= match_m else level(b, label))
    return out


_coord = st.floats(-30, 30, allow_nan=False)
_size = st.floats(0.3, 6.0, allow_nan=False)
_boxes = st.lists(st.tuples(_coord, _coord, _size, _size, _size, st.sampled_from([CAR, PED])), max_size=12)


@settings(max_examples=60, deadline=None)
@given(g=_boxes, p=_boxes, match_m=st.floats(0.5, 5.0))
def test_prediction_size_levels_match_brute_force(g, p, match_m):
    def arr(items):
        b = np.array([box(x, y, l, w, h) for x, y, l, w, h, _ in items], dtype=float).reshape(-1, 9)
        return b, np.array([c for *_, c in items], dtype=np.int64)

    gb, gl = arr(g)
    pb, pl = arr(p)
    cuts = size_cut_points({"s": gt(gb.tolist(), gl.tolist())})
    got = prediction_size_levels(pb, pl, gb, gl, cuts, "matched_gt", match_m)
    assert got.tolist() == _brute_force_levels(pb, pl, gb, gl, cuts, match_m)


@settings(max_examples=25, deadline=None)
@given(scale=st.lists(st.floats(0.8, 1.25), min_size=9, max_size=9))
def test_a_detector_with_only_size_error_is_perfect_in_every_size_bin(scale):
    # Nine cars far enough apart (3 m) that each prediction's nearest car is its own; every
    # prediction has the right centre but a volume off by up to 25 %.
    cars = [box(3 * i - 15, 10, float(v), 1.0, 1.0) for i, v in enumerate(range(1, 10))]
    preds = [box(b[0], b[1], b[3] * s, 1.0, 1.0) for b, s in zip(cars, scale)]
    out = breakdown_metrics({"s": gt(cars, [CAR] * 9)}, {"s": pred(preds, [CAR] * 9)}, {"s": False})
    assert out["size"] == pytest.approx({"small": 1.0, "moderate": 1.0, "large": 1.0})
