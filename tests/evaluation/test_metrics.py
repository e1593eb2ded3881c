"""The nuScenes detection metric: hand-computed cases, a brute-force reference, properties.

Parity with nuscenes-devkit itself is checked by ``make parity`` (tools/parity/compare.py),
which needs its own venv (numpy<2); these tests run in the main venv.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.classes import ATTRIBUTE_TO_ID, CLASS_TO_ID, CLASSES
from contrastalign.evaluation.metrics import (
    DetectionConfig,
    MetricInputError,
    SampleGroundTruth,
    SamplePredictions,
    default_attributes,
    evaluate,
)

SETTINGS = settings(max_examples=40, deadline=None)
CAR = CLASS_TO_ID["car"]
PED = CLASS_TO_ID["pedestrian"]
BARRIER = CLASS_TO_ID["barrier"]
CONE = CLASS_TO_ID["traffic_cone"]
BICYCLE = CLASS_TO_ID["bicycle"]
# The devkit's 101 recall points. They are np.linspace's, not exactly j / 100: linspace[70] is
# 0.7000000000000001, so a highest recall of exactly 0.7 does not reach that point.
GRID = np.linspace(0, 1, 101)


def box(x, y, l=4.0, w=2.0, h=1.5, yaw=0.0, vx=0.0, vy=0.0, z=0.0):
    return [x, y, z, l, w, h, yaw, vx, vy]


def gt_sample(boxes, labels, attributes=None, num_pts=None, ego_xy=(0.0, 0.0), bike_racks=None):
    n = len(boxes)
    return SampleGroundTruth(
        boxes=np.array(boxes, dtype=float).reshape(-1, 9),
        labels=np.array(labels, dtype=np.int64),
        attributes=np.full(n, -1) if attributes is None else np.array(attributes),
        num_pts=np.full(n, 10) if num_pts is None else np.array(num_pts),
        ego_xy=np.array(ego_xy, dtype=float),
        bike_racks=np.zeros((0, 7)) if bike_racks is None else np.array(bike_racks, dtype=float),
    )


def pred_sample(boxes, scores, labels, attributes=None):
    return SamplePredictions(
        boxes=np.array(boxes, dtype=float).reshape(-1, 9),
        scores=np.array(scores, dtype=float),
        labels=np.array(labels, dtype=np.int64),
        attributes=None if attributes is None else np.array(attributes),
    )


def ap_from_precision_at(prec_at) -> float:
    """AP written out: precision at the recall points 11..100, clipped at 0.1, rescaled."""
    return sum(max(prec_at(GRID[j]) - 0.1, 0.0) for j in range(11, 101)) / 90 / 0.9


# --------------------------------------------------------------------------- hand-computed cases
def test_single_match_tp_errors_and_strict_thresholds():
    # The prediction is 1.25 m from the GT: a miss at 0.5 m and at 1 m, a hit at 2 m and 4 m.
    gt = gt_sample(
        [box(10, 5, 4.0, 2.0, 1.5, yaw=0.3, vx=1.0, vy=0.0)],
        [CAR],
        attributes=[ATTRIBUTE_TO_ID["vehicle.moving"]],
    )
    pr = pred_sample(
        [box(10.75, 6.0, 4.4, 1.8, 1.5, yaw=0.0, vx=1.3, vy=0.4)],
        [0.8],
        [CAR],
        attributes=[ATTRIBUTE_TO_ID["vehicle.parked"]],
    )
    r = evaluate({"s": gt}, {"s": pr})
    car = r.ap["car"]
    assert car[0.5] == 0.0 and car[1.0] == 0.0
    assert car[2.0] == pytest.approx(1.0) and car[4.0] == pytest.approx(1.0)
    # One match: precision 1 at every recall, so each error is the match's own error.
    inter = 4.0 * 1.8 * 1.5
    iou = inter / (4 * 2 * 1.5 + 4.4 * 1.8 * 1.5 - inter)
    e = r.class_tp_errors["car"]
    assert e["trans_err"] == pytest.approx(1.25)
    assert e["scale_err"] == pytest.approx(1 - iou)
    assert e["orient_err"] == pytest.approx(0.3)
    assert e["vel_err"] == pytest.approx(0.5)
    assert e["attr_err"] == pytest.approx(1.0)
    # mAP: car 0.5, the nine other classes 0. TP means: nanmean over classes, the others 1.0,
    # with traffic_cone undefined for orient/vel/attr and barrier for vel/attr.
    assert r.mean_ap == pytest.approx(0.05)
    expected_means = {
        "trans_err": (1.25 + 9) / 10,
        "scale_err": (1 - iou + 9) / 10,
        "orient_err": (0.3 + 8) / 9,
        "vel_err": (0.5 + 7) / 8,
        "attr_err": (1.0 + 7) / 8,
    }
    for m, v in expected_means.items():
        assert r.tp_errors[m] == pytest.approx(v)
    nds = (5 * 0.05 + sum(max(0.0, 1 - v) for v in expected_means.values())) / 10
    assert r.nds == pytest.approx(nds)


def test_tp_error_is_running_mean_interpolated_on_confidence():
    # Two GT, two hits with translation errors 0.2 (score 0.9) and 0.6 (score 0.6).
    # Recall 0.5 at confidence 0.9, recall 1 at 0.6; the confidence on the recall grid is 0.9
    # up to r = 0.5 and linear to 0.6 at r = 1; the running mean of the error is 0.2, then 0.4,
    # so the error curve is 0.2 up to r = 0.5 and 0.2 + 0.4 (r - 0.5) after it.
    gt = gt_sample([box(0, 10), box(20, 10)], [CAR, CAR])
    pr = pred_sample([box(0.2, 10), box(20.6, 10)], [0.9, 0.6], [CAR, CAR])
    r = evaluate({"s": gt}, {"s": pr})
    curve = [0.2 if j <= 50 else 0.2 + 0.4 * (j / 100 - 0.5) for j in range(11, 101)]
    assert r.class_tp_errors["car"]["trans_err"] == pytest.approx(sum(curve) / len(curve))
    assert r.class_tp_errors["car"]["trans_err"] == pytest.approx(23.1 / 90)


def test_nan_gt_velocity_is_skipped_by_the_running_mean():
    # First match (score 0.9) has NaN GT velocity, second (0.6) a velocity error of 0.5.
    # Running mean: [0 (no number yet: 0, as in the devkit), 0.5].
    gt = gt_sample([box(0, 10, vx=np.nan, vy=np.nan), box(20, 10, vx=1.0)], [CAR, CAR])
    pr = pred_sample([box(0, 10, vx=3.0), box(20, 10, vx=1.5)], [0.9, 0.6], [CAR, CAR])
    r = evaluate({"s": gt}, {"s": pr})
    curve = [0.0 if j <= 50 else 0.5 * (j / 100 - 0.5) / 0.5 for j in range(11, 101)]
    assert r.class_tp_errors["car"]["vel_err"] == pytest.approx(sum(curve) / 90)
    # All GT velocities NaN: the error counts as maximal (1.0).
    gt = gt_sample([box(0, 10, vx=np.nan, vy=np.nan)], [CAR])
    r = evaluate({"s": gt}, {"s": pred_sample([box(0, 10)], [0.9], [CAR])})
    assert r.class_tp_errors["car"]["vel_err"] == 1.0


def test_missing_gt_attribute_gives_max_attr_error_only_when_all_missing():
    gt = gt_sample([box(0, 10), box(20, 10)], [CAR, CAR], attributes=[-1, ATTRIBUTE_TO_ID["vehicle.parked"]])
    pr = pred_sample([box(0, 10), box(20, 10)], [0.9, 0.6], [CAR, CAR], attributes=[5, 6])
    r = evaluate({"s": gt}, {"s": pr})
    assert r.class_tp_errors["car"]["attr_err"] == pytest.approx(0.0)  # [skip, correct] -> 0
    gt = gt_sample([box(0, 10)], [CAR], attributes=[-1])
    r = evaluate({"s": gt}, {"s": pred_sample([box(0, 10)], [0.9], [CAR], attributes=[5])})
    assert r.class_tp_errors["car"]["attr_err"] == 1.0


def test_precision_is_interpolated_without_envelope():
    # Three GT; predictions by score: hit, miss, hit, hit. Precision [1, 1/2, 2/3, 3/4] at recall
    # [1/3, 1/3, 2/3, 1]: np.interp keeps the dip (no monotone envelope) and joins the points.
    gt = gt_sample([box(0, 10), box(20, 10), box(0, 25)], [CAR] * 3)
    pr = pred_sample([box(0, 10), box(40, 0), box(20, 10), box(0, 25)], [0.9, 0.8, 0.7, 0.6], [CAR] * 4)
    r = evaluate({"s": gt}, {"s": pr})

    def prec_at(x):
        if x <= 1 / 3:
            return 1.0
        if x <= 2 / 3:
            return 0.5 + (x - 1 / 3) / (1 / 3) * (2 / 3 - 0.5)
        return 2 / 3 + (x - 2 / 3) / (1 / 3) * (0.75 - 2 / 3)

    for th in (0.5, 1.0, 2.0, 4.0):
        assert r.ap["car"][th] == pytest.approx(ap_from_precision_at(prec_at), abs=1e-12)
    np.testing.assert_allclose(r.curves[("car", 2.0)].precision, [prec_at(x) for x in GRID], atol=1e-12)


def test_low_recall_gives_zero_ap_and_unit_tp_errors():
    # 1 of 10 GT found: recall 0.1 is not above min_recall, so AP = 0 and TP errors = 1.
    gt = gt_sample([box(5 * i, 10) for i in range(10)], [CAR] * 10)
    r = evaluate({"s": gt}, {"s": pred_sample([box(0, 10)], [0.9], [CAR])})
    assert r.ap["car"][2.0] == 0.0
    assert all(r.class_tp_errors["car"][m] == 1.0 for m in r.class_tp_errors["car"])


def test_orientation_period_and_undefined_errors():
    flipped = math.pi - 0.1
    gt = gt_sample([box(0, 10, yaw=0.1), box(10, 10, 0.5, 2.5, 1.0, yaw=0.1), box(20, 10, 0.4, 0.4, 1.0)],
                   [CAR, BARRIER, CONE])  # fmt: skip
    pr = pred_sample(
        [
            box(0, 10, yaw=0.1 + flipped),
            box(10, 10, 0.5, 2.5, 1.0, yaw=0.1 + flipped),
            box(20, 10, 0.4, 0.4, 1.0),
        ],
        [0.9, 0.9, 0.9],
        [CAR, BARRIER, CONE],
    )
    r = evaluate({"s": gt}, {"s": pr})
    assert r.class_tp_errors["car"]["orient_err"] == pytest.approx(flipped)  # period 2 pi
    assert r.class_tp_errors["barrier"]["orient_err"] == pytest.approx(0.1)  # period pi
    for m in ("orient_err", "vel_err", "attr_err"):
        assert math.isnan(r.class_tp_errors["traffic_cone"][m])
    for m in ("vel_err", "attr_err"):
        assert math.isnan(r.class_tp_errors["barrier"][m])
    d = r.to_dict()
    assert math.isnan(d["per_class"]["traffic_cone"]["AOE"])
    json.dumps(d)  # NaN is allowed in the JSON output


# --------------------------------------------------------------------------- tie order
def test_equal_scores_across_samples_go_to_the_later_sample_first():
    # One car GT in sample "b"; one hit in "b" and one miss in the other sample, equal scores.
    # Samples are taken in the predictions' insertion order and ties go to the higher index
    # first (devkit sorted((v, i))[::-1]), so the prediction of the later sample comes first.
    gt = {"a": gt_sample([], []), "b": gt_sample([box(0, 10)], [CAR])}
    pr_hit_in_b = {
        "a": pred_sample([box(30, 30)], [0.5], [CAR]),
        "b": pred_sample([box(0, 10)], [0.5], [CAR]),
    }
    r = evaluate(gt, pr_hit_in_b)
    # Hit first: precision [1, 1/2] at recall [1, 1]; 1 below recall 1, 1/2 at recall 1.
    assert r.ap["car"][2.0] == pytest.approx(ap_from_precision_at(lambda x: 1.0 if x < 1 else 0.5))
    # Same scene with the GT in "a": now the miss (in "b") comes first: precision 0 then 1/2.
    gt2 = {"a": gt_sample([box(0, 10)], [CAR]), "b": gt_sample([], [])}
    pr2 = {"a": pred_sample([box(0, 10)], [0.5], [CAR]), "b": pred_sample([box(30, 30)], [0.5], [CAR])}
    r2 = evaluate(gt2, pr2)
    assert r2.ap["car"][2.0] == pytest.approx(ap_from_precision_at(lambda x: 0.5 * x))


def test_tie_order_follows_the_predictions_insertion_order_not_the_token_order():
    # The same two samples, listed "z" then "a" (sorted order is the other way round). With the
    # hit in "a", listed last, the hit is processed first; listed first, it comes second.
    gt = {"z": gt_sample([], []), "a": gt_sample([box(0, 10)], [CAR])}
    hit, miss = pred_sample([box(0, 10)], [0.5], [CAR]), pred_sample([box(30, 30)], [0.5], [CAR])
    hit_first = ap_from_precision_at(lambda x: 1.0 if x < 1 else 0.5)
    miss_first = ap_from_precision_at(lambda x: 0.5 * x)
    assert evaluate(gt, {"z": miss, "a": hit}).ap["car"][2.0] == pytest.approx(hit_first)
    assert evaluate(gt, {"a": hit, "z": miss}).ap["car"][2.0] == pytest.approx(miss_first)
    # The ground truth's order plays no part (the devkit matches within a sample only).
    assert evaluate(dict(reversed(list(gt.items()))), {"z": miss, "a": hit}).ap["car"][2.0] == pytest.approx(
        hit_first
    )


def test_equal_scores_within_a_sample_go_to_the_later_box_first():
    gt = {"s": gt_sample([box(0, 10)], [CAR])}
    miss_then_hit = evaluate(gt, {"s": pred_sample([box(30, 30), box(0, 10)], [0.5, 0.5], [CAR, CAR])})
    hit_then_miss = evaluate(gt, {"s": pred_sample([box(0, 10), box(30, 30)], [0.5, 0.5], [CAR, CAR])})
    # Listed miss-then-hit means processed hit-then-miss, and the other way round.
    assert miss_then_hit.ap["car"][2.0] == pytest.approx(
        ap_from_precision_at(lambda x: 1.0 if x < 1 else 0.5)
    )
    assert hit_then_miss.ap["car"][2.0] == pytest.approx(ap_from_precision_at(lambda x: 0.5 * x))


def test_equidistant_gt_goes_to_the_first_listed():
    # The first prediction is 1 m from both GT and takes GT 0 (listed first). The second is
    # 0.3 m from GT 0 and 2.02 m from GT 1: a miss at 2 m, a hit at 4 m.
    gt = {"s": gt_sample([box(10, 0), box(10, 2)], [CAR, CAR])}
    pr = {"s": pred_sample([box(10, 1), box(9.7, 0)], [0.9, 0.8], [CAR, CAR])}
    r = evaluate(gt, pr)
    # Precision [1, 1/2] at recall [1/2, 1/2]: np.interp gives 1 below r = 1/2, the last
    # duplicate's 1/2 at r = 1/2 itself, and 0 beyond the highest recall.
    assert r.ap["car"][2.0] == pytest.approx(
        ap_from_precision_at(lambda x: 1.0 if x < 0.5 else (0.5 if x == 0.5 else 0.0))
    )
    assert r.ap["car"][4.0] == pytest.approx(1.0)


# --------------------------------------------------------------------------- filtering
def test_range_is_strict_for_gt_and_predictions_from_the_ego_position():
    ego = (1.0, -2.0)
    # A car exactly 50 m from the ego is out; one just inside is in; a pedestrian at 45 m is out.
    gt = gt_sample(
        [box(51.0, -2.0), box(1.0, 47.999), box(46.0, -2.0, 0.7, 0.7, 1.8)], [CAR, CAR, PED], ego_xy=ego
    )
    pr = pred_sample(
        [box(51.0, -2.0), box(1.0, 47.999), box(46.0, -2.0, 0.7, 0.7, 1.8)], [0.9, 0.8, 0.7], [CAR, CAR, PED]
    )
    r = evaluate({"s": gt}, {"s": pr})
    assert r.num_gt["car"] == 1 and r.num_pred["car"] == 1
    assert r.num_gt["pedestrian"] == 0 and r.num_pred["pedestrian"] == 0
    assert r.ap["car"][0.5] == pytest.approx(1.0)
    # A prediction just outside the range, on a GT just inside: GT kept, prediction dropped.
    gt = gt_sample([box(49.99, 0.0)], [CAR])
    r = evaluate({"s": gt}, {"s": pred_sample([box(50.0, 0.0)], [0.9], [CAR])})
    assert r.num_gt["car"] == 1 and r.num_pred["car"] == 0 and r.ap["car"][4.0] == 0.0


def test_zero_point_gt_is_dropped_and_unknown_count_kept():
    gt = gt_sample([box(0, 10), box(20, 10), box(0, 20)], [CAR, CAR, CAR], num_pts=[0, 5, -1])
    pr = pred_sample([box(0, 10), box(20, 10), box(0, 20)], [0.9, 0.8, 0.7], [CAR] * 3)
    r = evaluate({"s": gt}, {"s": pr})
    assert r.num_gt["car"] == 2
    # The prediction on the dropped GT is now a false positive, ranked first.
    assert r.ap["car"][2.0] == pytest.approx(
        ap_from_precision_at(lambda x: 0.5 + (2 / 3 - 0.5) * (x - 0.5) / 0.5 if x >= 0.5 else x)
    )


def test_bicycles_in_bike_racks_are_dropped():
    rack = [10.0, 10.0, 0.0, 6.0, 2.0, 2.0, math.pi / 2]  # 6 m along y, 2 m along x
    gt = gt_sample(
        [box(10.5, 12.5, 1.7, 0.6, 1.3), box(12.0, 10.0, 1.7, 0.6, 1.3), box(10.0, 10.0)],
        [BICYCLE, BICYCLE, CAR],
        bike_racks=[rack],
    )
    pr = pred_sample(gt.boxes, [0.9, 0.8, 0.7], [BICYCLE, BICYCLE, CAR])
    r = evaluate({"s": gt}, {"s": pr})
    # The first bicycle lies in the rack (|dx| <= 1, |dy| <= 3): dropped, GT and prediction.
    assert r.num_gt["bicycle"] == 1 and r.num_pred["bicycle"] == 1
    assert r.num_gt["car"] == 1  # only bicycles and motorcycles are filtered
    assert r.ap["bicycle"][0.5] == pytest.approx(1.0)


# --------------------------------------------------------------------------- attributes
@pytest.mark.parametrize(
    ("cls", "fast", "slow"),
    [
        ("car", "vehicle.moving", "vehicle.parked"),
        ("truck", "vehicle.moving", "vehicle.parked"),
        ("bus", "vehicle.moving", "vehicle.stopped"),
        ("trailer", "vehicle.moving", "vehicle.parked"),
        ("construction_vehicle", "vehicle.moving", "vehicle.parked"),
        ("pedestrian", "pedestrian.moving", "pedestrian.standing"),
        ("motorcycle", "cycle.with_rider", "cycle.without_rider"),
        ("bicycle", "cycle.with_rider", "cycle.without_rider"),
        ("traffic_cone", None, None),
        ("barrier", None, None),
    ],
)
def test_default_attributes_follow_mmdet3d(cls, fast, slow):
    boxes = np.array([box(0, 0, vx=0.3), box(0, 0, vx=0.12, vy=0.16), box(0, 0, vx=np.nan)])  # 0.3, 0.2, NaN
    got = default_attributes(boxes, [CLASS_TO_ID[cls]] * 3)

    def aid(name):
        return -1 if name is None else ATTRIBUTE_TO_ID[name]

    assert got.tolist() == [aid(fast), aid(slow), aid(slow)]  # 0.2 m/s is not above the threshold


# --------------------------------------------------------------------------- input errors
def test_input_errors_name_the_sample_and_field():
    gt = {"tok1": gt_sample([box(0, 10)], [CAR])}
    with pytest.raises(MetricInputError, match="tok1.*SamplePredictions.boxes has shape"):
        evaluate(gt, {"tok1": SamplePredictions(np.zeros((1, 7)), [0.5], [CAR])})
    with pytest.raises(MetricInputError, match="no predictions entry.*SamplePredictions.empty"):
        evaluate(gt, {})
    with pytest.raises(MetricInputError, match="tok1.*labels must be class ids"):
        evaluate(gt, {"tok1": pred_sample([box(0, 0)], [0.5], [10])})
    with pytest.raises(MetricInputError, match="tok1.*SampleGroundTruth.num_pts has length 2"):
        evaluate(
            {"tok1": gt_sample([box(0, 10)], [CAR], num_pts=[1, 2])}, {"tok1": SamplePredictions.empty()}
        )
    with pytest.raises(MetricInputError, match="tok1.*scores has non-finite"):
        evaluate(gt, {"tok1": pred_sample([box(0, 0)], [np.nan], [CAR])})


def test_more_than_500_predictions_per_sample_is_refused():
    gt = {"s": gt_sample([box(0, 10)], [CAR])}
    many = pred_sample([box(0, 10)] * 501, np.linspace(0.1, 0.9, 501), [CAR] * 501)
    with pytest.raises(MetricInputError, match="501 predictions.*at most 500"):
        evaluate(gt, {"s": many})
    r = evaluate(gt, {"s": many}, DetectionConfig(max_boxes_per_sample=None))
    assert r.num_pred["car"] == 501
    evaluate(gt, {"s": many.subset(np.arange(501) < 500)})  # exactly 500 is fine


# --------------------------------------------------------------------------- brute-force reference
def reference_ap(gt, preds, cls: int, th: float) -> float:
    """The devkit's AP, as plain loops: one flat list of predictions in the predictions' order
    (the results file's), sorted((score, index))[::-1], each matched to the nearest untaken GT
    of its sample."""
    npos = 0
    flat = []
    for tok in preds:
        g = gt[tok]
        keep_g = [
            i
            for i in range(len(g.boxes))
            if g.labels[i] == cls
            and math.hypot(g.boxes[i][0] - g.ego_xy[0], g.boxes[i][1] - g.ego_xy[1]) < 50
            and g.num_pts[i] != 0
        ]
        npos += len(keep_g)
        p = preds[tok]
        for k in range(len(p.boxes)):
            b = p.boxes[k]
            if p.labels[k] == cls and math.hypot(b[0] - g.ego_xy[0], b[1] - g.ego_xy[1]) < 50:
                flat.append((tok, b, float(p.scores[k]), [g.boxes[i] for i in keep_g]))
    if npos == 0:
        return 0.0
    order = [i for _, i in sorted((item[2], i) for i, item in enumerate(flat))][::-1]
    taken = set()
    hits = []
    for i in order:
        tok, b, _, gts = flat[i]
        best, best_j = math.inf, None
        for j, gb in enumerate(gts):
            d = math.hypot(b[0] - gb[0], b[1] - gb[1])
            if (tok, j) not in taken and d < best:
                best, best_j = d, j
        hits.append(best < th)
        if best < th:
            taken.add((tok, best_j))
    if not any(hits):
        return 0.0
    tp = np.cumsum(hits)
    fp = np.cumsum([not h for h in hits])
    prec = np.interp(GRID, tp / npos, tp / (tp + fp), right=0)
    return float(np.mean(np.maximum(prec[11:] - 0.1, 0))) / 0.9


coord = st.sampled_from([0.0, 0.3, 0.6, 1.0, 1.5, 2.5, 4.0])


@st.composite
def scenes(draw, max_samples=4):
    """Few samples of cars on a small lattice (so that matches compete) with tied scores."""
    n_samples = draw(st.integers(1, max_samples))
    tokens = draw(
        st.lists(
            st.text("abcdef", min_size=1, max_size=3), min_size=n_samples, max_size=n_samples, unique=True
        )
    )
    gt, preds = {}, {}
    for tok in tokens:
        n_gt = draw(st.integers(0, 4))
        g_boxes = [box(draw(coord), draw(coord) + 20) for _ in range(n_gt)]
        pts = [draw(st.sampled_from([0, 3, 7])) for _ in range(n_gt)]
        n_pred = draw(st.integers(0, 5))
        p_boxes = [box(draw(coord), draw(coord) + 20) for _ in range(n_pred)]
        scores = [draw(st.sampled_from([0.25, 0.5, 0.75, 1.0])) for _ in range(n_pred)]
        gt[tok] = gt_sample(g_boxes, [CAR] * n_gt, num_pts=pts)
        preds[tok] = pred_sample(p_boxes, scores, [CAR] * n_pred)
    return gt, preds


@SETTINGS
@given(scenes())
def test_ap_matches_brute_force_reference(scene):
    gt, preds = scene
    r = evaluate(gt, preds)
    for th in (0.5, 1.0, 2.0, 4.0):
        assert r.ap["car"][th] == pytest.approx(reference_ap(gt, preds, CAR, th), abs=1e-12)


def _same_result(a, b, tol=0.0) -> None:
    da, db = json.dumps(a.to_dict(), sort_keys=True), json.dumps(b.to_dict(), sort_keys=True)
    if tol == 0.0:
        assert da == db
        return
    fa, fb = _flatten(a.to_dict()), _flatten(b.to_dict())
    assert fa.keys() == fb.keys()
    for k in fa:
        assert (math.isnan(fa[k]) and math.isnan(fb[k])) or abs(fa[k] - fb[k]) <= tol, k


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = float(v)
    return out


@st.composite
def rich_scenes(draw):
    """All classes, random sizes, yaws, velocities and distinct scores (no ties)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n_samples = draw(st.integers(1, 5))
    gt, preds = {}, {}
    for s in range(n_samples):
        m = int(rng.integers(0, 12))
        g = np.concatenate(
            [rng.uniform(-45, 45, (m, 2)), rng.uniform(-1, 1, (m, 1)), rng.uniform(0.3, 6, (m, 3)),
             rng.uniform(-4, 4, (m, 1)), rng.normal(0, 2, (m, 2))], 1)  # fmt: skip
        labels = rng.integers(0, len(CLASSES), m)
        attrs = rng.integers(-1, 8, m)
        keep = rng.random(m) < 0.8
        p = g[keep] + np.concatenate([rng.normal(0, 0.8, (keep.sum(), 2)), np.zeros((keep.sum(), 7))], 1)
        k_fp = int(rng.integers(0, 4))
        fp = np.concatenate(
            [
                rng.uniform(-45, 45, (k_fp, 2)),
                np.zeros((k_fp, 1)),
                rng.uniform(0.3, 6, (k_fp, 3)),
                np.zeros((k_fp, 3)),
            ],
            1,
        )
        p_labels = np.concatenate([labels[keep], rng.integers(0, len(CLASSES), k_fp)])
        gt[f"s{s}"] = gt_sample(
            g, labels, attributes=attrs, num_pts=rng.integers(0, 4, m), ego_xy=rng.normal(0, 1, 2)
        )
        # Continuous scores: distinct with probability 1, so no tie-breaking is involved.
        preds[f"s{s}"] = pred_sample(np.concatenate([p, fp]), rng.uniform(0.01, 1, len(p_labels)), p_labels)
    return gt, preds


@SETTINGS
@given(rich_scenes(), st.randoms(use_true_random=False))
def test_result_does_not_depend_on_sample_order(scene, rnd):
    gt, preds = scene
    keys = list(gt)
    rnd.shuffle(keys)
    reordered = evaluate({k: gt[k] for k in keys}, {k: preds[k] for k in reversed(keys)})
    _same_result(evaluate(gt, preds), reordered)
    # Without tied scores neither the order nor the token names change anything.
    names = dict(zip(keys, [f"renamed{i}" for i in rnd.sample(range(len(keys)), len(keys))]))
    renamed = evaluate({names[k]: gt[k] for k in keys}, {names[k]: preds[k] for k in keys})
    _same_result(evaluate(gt, preds), renamed, tol=1e-12)


@SETTINGS
@given(rich_scenes(), st.floats(-math.pi, math.pi), st.floats(-500, 500), st.floats(-500, 500))
def test_result_does_not_depend_on_the_frame(scene, theta, tx, ty):
    """A rigid motion of a sample's frame (boxes, yaw, velocity, ego position, racks) changes nothing."""
    gt, preds = scene
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])

    def move(b):
        b = np.array(b, dtype=float).copy()
        b[:, :2] = b[:, :2] @ R.T + [tx, ty]
        b[:, 6] += theta
        b[:, 7:9] = b[:, 7:9] @ R.T
        return b

    gt2 = {
        t: SampleGroundTruth(move(g.boxes), g.labels, g.attributes, g.num_pts, R @ g.ego_xy + [tx, ty])
        for t, g in gt.items()
    }
    pr2 = {t: SamplePredictions(move(p.boxes), p.scores, p.labels) for t, p in preds.items()}
    _same_result(evaluate(gt, preds), evaluate(gt2, pr2), tol=1e-9)


@SETTINGS
@given(rich_scenes(), st.randoms(use_true_random=False))
def test_box_order_within_a_sample_does_not_matter_without_ties(scene, rnd):
    gt, preds = scene
    gt2, pr2 = {}, {}
    for t in gt:
        gi = list(range(len(gt[t].boxes)))
        pi = list(range(len(preds[t].boxes)))
        rnd.shuffle(gi)
        rnd.shuffle(pi)
        g = gt[t]
        gt2[t] = SampleGroundTruth(g.boxes[gi], g.labels[gi], g.attributes[gi], g.num_pts[gi], g.ego_xy)
        pr2[t] = SamplePredictions(preds[t].boxes[pi], preds[t].scores[pi], preds[t].labels[pi])
    _same_result(evaluate(gt, preds), evaluate(gt2, pr2), tol=1e-12)


@SETTINGS
@given(rich_scenes())
def test_perfect_predictions_give_ap_one_and_zero_errors(scene):
    gt, _ = scene
    preds = {}
    for i, (t, g) in enumerate(sorted(gt.items())):
        # Predict exactly the GT with points (a prediction on a dropped 0-point GT is a false positive).
        g = g.subset(g.num_pts != 0)
        n = len(g.boxes)
        preds[t] = pred_sample(
            np.nan_to_num(g.boxes), 1.0 - (np.arange(n) + 20 * i) / 1000, g.labels, g.attributes
        )
    r = evaluate(gt, preds)
    for cname in CLASSES:
        if r.num_gt[cname] == 0:
            assert r.mean_ap_per_class[cname] == 0.0
            continue
        for th in (0.5, 1.0, 2.0, 4.0):
            assert r.ap[cname][th] == pytest.approx(1.0)
        for m in ("trans_err", "scale_err"):
            assert r.class_tp_errors[cname][m] == pytest.approx(0.0, abs=1e-12)
        if cname != "traffic_cone":
            assert r.class_tp_errors[cname]["orient_err"] == pytest.approx(0.0, abs=1e-12)
    present = [c for c in CLASSES if r.num_gt[c]]
    assert r.mean_ap == pytest.approx(len(present) / 10)


@SETTINGS
@given(rich_scenes())
def test_no_predictions_give_zero_ap(scene):
    gt, _ = scene
    r = evaluate(gt, {t: SamplePredictions.empty() for t in gt})
    assert r.mean_ap == 0.0 and r.nds == 0.0
    for cname in CLASSES:
        assert all(v == 0.0 for v in r.ap[cname].values())
        for v in r.class_tp_errors[cname].values():
            assert v == 1.0 or (math.isnan(v) and cname in ("traffic_cone", "barrier"))


# --------------------------------------------------------------------------- from a Sample
def test_from_sample_takes_ego_position_and_point_counts():
    from factories import make_sample

    lidar2ego = np.eye(4)
    lidar2ego[:3, 3] = [0.9, 0.0, 1.8]  # LIDAR_TOP sits 0.9 m ahead of the ego origin
    s = make_sample(seed=3, n_boxes=4).replace(lidar2ego=lidar2ego, num_radar_pts=np.array([0, 2, 0, 1]))
    g = SampleGroundTruth.from_sample(s)
    np.testing.assert_allclose(g.ego_xy, [-0.9, 0.0])
    np.testing.assert_array_equal(g.num_pts, s.num_lidar_pts + np.array([0, 2, 0, 1]))
    aug = np.eye(4)
    aug[0, 3] = 1.0
    with pytest.raises(MetricInputError, match="lidar_aug is not identity"):
        SampleGroundTruth.from_sample(s.replace(lidar_aug=aug))


def test_transformed_rotates_and_projects_heading_and_velocity():
    # A frame tilted by 30 degrees about y: x' = x cos + z sin, z' = -x sin + z cos.
    th = math.radians(30)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]]
    T[:3, 3] = [100.0, -50.0, 2.0]
    g = gt_sample([box(2.0, 3.0, yaw=math.pi / 4, vx=1.0, vy=1.0, z=1.0)], [CAR])
    moved = g.transformed(T, ego_xy=[100.0, -50.0])
    b = moved.boxes[0]
    np.testing.assert_allclose(
        b[:3], [100 + 2 * math.cos(th) + math.sin(th), -47.0, 2 - 2 * math.sin(th) + math.cos(th)]
    )
    # Heading (1, 1, 0)/sqrt2 -> (cos th, 1, -sin th)/sqrt2: yaw atan(1 / cos th); same for velocity.
    assert b[6] == pytest.approx(math.atan2(1, math.cos(th)))
    np.testing.assert_allclose(b[7:9], [math.cos(th), 1.0])
    np.testing.assert_allclose(b[3:6], [4.0, 2.0, 1.5])
    np.testing.assert_allclose(moved.ego_xy, [100.0, -50.0])
    p = pred_sample(g.boxes, [0.5], [CAR]).transformed(T)
    np.testing.assert_allclose(p.boxes, moved.boxes)
    with pytest.raises(MetricInputError, match="rigid transform"):
        g.transformed(2 * np.eye(4), ego_xy=[0, 0])
