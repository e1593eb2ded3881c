"""The nuScenes results file: written and read back, its conventions checked by hand (size
(w, l, h), the quaternion of the yaw, attribute names), its order kept, bad files refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from contrastalign.classes import ATTRIBUTES, CLASSES
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions, evaluate
from contrastalign.evaluation.nuscenes_results import (
    MAX_BOXES_PER_SAMPLE,
    ResultsFormatError,
    quaternion_yaw,
    read_results,
    results_meta,
    sample_results,
    write_results,
    yaw_to_quaternion,
)

CAR, PED, CONE = CLASSES.index("car"), CLASSES.index("pedestrian"), CLASSES.index("traffic_cone")
META = results_meta(use_camera=True, use_lidar=True)


def _preds(rng, n, levels=None):
    boxes = np.c_[
        rng.uniform(-40, 40, (n, 2)) + [1000.0, -2000.0],
        rng.uniform(-1, 1, n),
        rng.uniform(0.5, 5, (n, 3)),
        rng.uniform(-math.pi, math.pi, n),
        rng.normal(0, 2, (n, 2)),
    ]
    scores = rng.uniform(0, 1, n)
    if levels:
        scores = np.ceil(scores * levels) / levels
    return SamplePredictions(boxes, scores, rng.integers(0, len(CLASSES), n))


def test_one_box_by_hand(tmp_path):
    # A car at (10, 20, 1), l=4, w=2, h=1.5, heading +y (yaw pi/2), moving at 3 m/s along +y.
    pred = SamplePredictions([[10, 20, 1, 4, 2, 1.5, math.pi / 2, 0, 3]], [0.75], [CAR])
    (entry,) = sample_results("tok", pred)
    assert entry["sample_token"] == "tok" and entry["detection_name"] == "car"
    assert entry["translation"] == [10.0, 20.0, 1.0]
    assert entry["size"] == [2.0, 4.0, 1.5]  # nuScenes (w, l, h)
    w, x, y, z = entry["rotation"]
    assert (w, x, y, z) == pytest.approx((math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)))
    assert entry["velocity"] == [0.0, 3.0]
    assert entry["attribute_name"] == "vehicle.moving"  # mmdet3d: a car faster than 0.2 m/s
    assert isinstance(entry["detection_score"], float) and entry["detection_score"] == 0.75
    slow = sample_results("tok", SamplePredictions([[0, 0, 0, 1, 1, 1, 0, 0.1, 0]], [0.5], [PED]))
    cone = sample_results("tok", SamplePredictions([[0, 0, 0, 1, 1, 1, 0, 5, 0]], [0.5], [CONE]))
    assert slow[0]["attribute_name"] == "pedestrian.standing" and cone[0]["attribute_name"] == ""


def test_quaternion_yaw_is_the_heading_of_the_rotated_x_axis():
    rng = np.random.default_rng(0)
    yaw = rng.uniform(-math.pi, math.pi, 50)
    assert np.allclose(quaternion_yaw(yaw_to_quaternion(yaw)), yaw, atol=1e-12)
    # A tilted box (roll and pitch, as mmdet3d writes LiDAR-frame boxes): the yaw is the heading
    # of the rotated x axis, read off a rotation matrix built independently from axis angles.
    for a, b, c in rng.uniform(-0.3, 0.3, (20, 3)) + [0, 0, 1.0]:
        Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
        Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
        R = Rz @ Ry @ Rx
        # Quaternion of R (R is close to a z rotation, so w is far from 0).
        w = math.sqrt(1 + R[0, 0] + R[1, 1] + R[2, 2]) / 2
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
        assert quaternion_yaw(np.array(q) * 3.0)[0] == pytest.approx(math.atan2(R[1, 0], R[0, 0]), abs=1e-12)


def test_round_trip_keeps_boxes_order_and_scores(tmp_path):
    rng = np.random.default_rng(1)
    preds = {f"s{9 - i}": _preds(rng, int(rng.integers(0, 30)), levels=3) for i in range(8)}
    path = write_results(tmp_path / "r.json", preds, META)
    meta, back = read_results(path)
    assert meta == META
    assert list(back) == list(preds)  # the file keeps the mapping's order (not sorted: s9 first)
    assert list(json.loads(path.read_text())["results"]) == list(preds)
    for t, p in preds.items():
        q = back[t]
        assert np.array_equal(q.boxes[:, [0, 1, 2, 3, 4, 5, 7, 8]], p.boxes[:, [0, 1, 2, 3, 4, 5, 7, 8]])
        dyaw = np.angle(np.exp(1j * (q.boxes[:, 6] - p.boxes[:, 6])))
        assert np.all(np.abs(dyaw) < 1e-12)
        assert np.array_equal(q.scores, p.scores) and np.array_equal(q.labels, p.labels)


def test_scoring_the_file_is_scoring_the_predictions(tmp_path):
    """The metric on a written-and-read file equals the metric on the predictions it was written
    from (tied scores included: the order is kept)."""
    rng = np.random.default_rng(2)
    preds, gts = {}, {}
    for i in range(10):
        p = _preds(rng, 20, levels=2)
        t = f"tok{(7 * i) % 10}"
        preds[t] = p
        gt_boxes = p.boxes[:12].copy()
        gt_boxes[:, :2] += rng.normal(0, 0.8, (12, 2))
        gts[t] = SampleGroundTruth(
            gt_boxes, p.labels[:12], np.full(12, -1), np.ones(12, int), [1000.0, -2000.0]
        )
    _, back = read_results(write_results(tmp_path / "r.json", preds, META))
    a, b = evaluate(gts, preds).to_dict(), evaluate(gts, back).to_dict()
    assert a["mAP"] > 0.05
    assert a["mAP"] == pytest.approx(b["mAP"], abs=1e-12) and a["NDS"] == pytest.approx(b["NDS"], abs=1e-12)


def test_more_than_500_keeps_the_500_best_in_their_order():
    rng = np.random.default_rng(3)
    p = _preds(rng, MAX_BOXES_PER_SAMPLE + 20)
    with pytest.warns(UserWarning, match="520 detections"):
        entries = sample_results("tok", p)
    assert len(entries) == MAX_BOXES_PER_SAMPLE
    kept = np.sort(np.argsort(-p.scores, kind="stable")[:MAX_BOXES_PER_SAMPLE])
    assert [e["detection_score"] for e in entries] == [float(s) for s in p.scores[kept]]


def _write(path, results, meta=META):
    path.write_text(json.dumps({"meta": meta, "results": results}))
    return path


GOOD = {
    "sample_token": "a",
    "translation": [1.0, 2.0, 0.5],
    "size": [2.0, 4.0, 1.5],
    "rotation": [1.0, 0.0, 0.0, 0.0],
    "velocity": [0.0, 0.0],
    "detection_name": "car",
    "detection_score": 0.5,
    "attribute_name": "vehicle.parked",
}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"detection_name": "van"}, "'detection_name' 'van' is not a detection class"),
        ({"attribute_name": "vehicle.flying"}, "'attribute_name' 'vehicle.flying' is not an attribute"),
        ({"size": [2.0, 0.0, 1.0]}, "'size' must be positive"),
        ({"translation": [1.0, 2.0]}, "'translation' must be a list of 3 numbers"),
        ({"sample_token": "b"}, "'sample_token' is 'b', but the box is listed under 'a'"),
        ({"detection_score": "high"}, "'detection_score' must be a finite number"),
        ({"rotation": [0.0, 0.0, 0.0, 0.0]}, "zero quaternion"),
    ],
)
def test_malformed_boxes_are_named(tmp_path, change, message):
    path = _write(tmp_path / "r.json", {"a": [GOOD, {**GOOD, **change}]})
    with pytest.raises(ResultsFormatError, match="sample 'a', box 1") as e:
        read_results(path)
    assert message in str(e.value)


def test_malformed_files_are_named(tmp_path):
    with pytest.raises(ResultsFormatError, match="lacks \\['attribute_name'\\]"):
        read_results(
            _write(tmp_path / "r.json", {"a": [{k: v for k, v in GOOD.items() if k != "attribute_name"}]})
        )
    with pytest.raises(ResultsFormatError, match="needs a 'meta' object"):
        (tmp_path / "m.json").write_text(json.dumps({"results": {}}))
        read_results(tmp_path / "m.json")
    with pytest.raises(ResultsFormatError, match="not valid JSON"):
        (tmp_path / "j.json").write_text("{")
        read_results(tmp_path / "j.json")
    with pytest.raises(
        ResultsFormatError, match="501 boxes, the nuScenes detection benchmark allows at most 500"
    ):
        read_results(_write(tmp_path / "big.json", {"a": [GOOD] * 501}))
    read_results(_write(tmp_path / "ok.json", {"a": [GOOD] * 500}))
    with pytest.raises(FileNotFoundError, match="results_json="):
        read_results(tmp_path / "none.json")
    with pytest.raises(ResultsFormatError, match="lacks \\['use_map'"):
        write_results(tmp_path / "w.json", {}, {"use_camera": True, "use_lidar": True, "use_radar": False})


def test_attribute_names_are_the_devkits():
    assert set(ATTRIBUTES) == {
        "cycle.with_rider",
        "cycle.without_rider",
        "pedestrian.moving",
        "pedestrian.sitting_lying_down",
        "pedestrian.standing",
        "vehicle.moving",
        "vehicle.parked",
        "vehicle.stopped",
    }
