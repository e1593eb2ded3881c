"""evaluation/matches.py: the retrieval statistics on a hand-computed scene, against a brute-force
loop on random scenes (hypothesis), and their edge cases (no camera proposal, a bad index)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.evaluation.matches import format_match_table, sample_match_counts, summarize


def _entry(lidar, camera, match, sim):
    return {
        "lidar_boxes": np.asarray(lidar, dtype=np.float32).reshape(-1, 2),
        "camera_boxes": np.asarray(camera, dtype=np.float32).reshape(-1, 2),
        "match": np.asarray(match, dtype=np.int64),
        "similarity": np.asarray(sim, dtype=np.float32),
    }


def test_hand_computed_scene():
    # GT objects at (0,0), (10,0) and (50,50). LiDAR proposals on the first two and one at
    # (20,0) on nothing; camera proposals at (0.5,0) and (9,0) on the first two, (30,0) on nothing.
    # LiDAR 0 matches camera 0 (the nearest, same object); LiDAR 1 matches camera 2 (20 m away,
    # not its nearest camera 1, and on no object); LiDAR 2 has no match.
    e = _entry([[0, 0], [10, 0], [20, 0]], [[0.5, 0], [9, 0], [30, 0]], [0, 2, -1], [0.8, 0.5, 0.0])
    gt = np.array([[0, 0, 0], [10, 0, 0], [50, 50, 0]], dtype=np.float32)
    s = summarize([sample_match_counts(e, gt, radius=2.0)])
    assert s["samples"] == 1
    assert s["lidar_proposals"] == 3 and s["camera_proposals"] == 3
    assert s["lidar_recall"] == pytest.approx(2 / 3) and s["camera_recall"] == pytest.approx(2 / 3)
    assert s["matched"] == pytest.approx(2 / 3)
    assert s["similarity"] == pytest.approx(0.65)
    assert s["match_distance_m"] == pytest.approx((0.5 + 20) / 2)  # median of [0.5, 20]
    assert s["nearest_distance_m"] == pytest.approx(1.0)  # median of [0.5, 1, 10]
    assert s["match_is_nearest"] == pytest.approx(1 / 2)
    assert s["same_object"] == pytest.approx(1 / 2)
    # Without listed candidates every camera proposal is one: both targets have theirs.
    assert s["targets"] == 2 and s["candidate_recall"] == 1.0
    assert s["same_object_matched"] == pytest.approx(1 / 2) and s["same_place"] == pytest.approx(1 / 2)
    # LiDAR 0 considered only camera 2 (on nothing) yet matched camera 0 (listed with a slot of
    # its own): its candidates hold no one on its object, but the match does.
    e2 = dict(e, candidates=np.array([[2, -1], [1, 0], [-1, -1]]))
    s2 = summarize([sample_match_counts(e2, gt, radius=2.0)])
    assert s2["candidate_recall"] == pytest.approx(2 / 2) and s2["same_object"] == pytest.approx(1 / 2)
    # A radius of 0.25 m: the LiDAR proposals still sit on their objects, the camera ones
    # (0.5 m and 1 m off) on none.
    s = summarize([sample_match_counts(e, gt, radius=0.25)])
    assert s["lidar_recall"] == pytest.approx(2 / 3) and s["camera_recall"] == 0
    assert s["same_object"] == 0


def test_sums_pool_over_samples():
    gt = np.array([[0.0, 0.0]])
    a = sample_match_counts(_entry([[0, 0]], [[0, 1]], [0], [0.9]), gt)
    b = sample_match_counts(_entry([[5, 5], [0, 0]], [[0, 0]], [-1, 0], [0.0, 0.5]), gt)
    s = summarize([a, b])
    assert s["samples"] == 2 and s["lidar_proposals"] == 1.5
    assert s["matched"] == pytest.approx(2 / 3) and s["similarity"] == pytest.approx(0.7)
    assert s["match_distance_m"] == pytest.approx(0.5)  # median of [1, 0]


def test_no_camera_proposal_gives_nan_not_an_error():
    s = summarize([sample_match_counts(_entry([[0, 0]], np.zeros((0, 2)), [-1], [0.0]), np.zeros((0, 9)))])
    assert s["matched"] == 0
    for key in ("similarity", "match_distance_m", "nearest_distance_m", "match_is_nearest", "same_place"):
        assert math.isnan(s[key]), key
    assert math.isnan(s["lidar_recall"])  # no GT object to find
    assert "nan" in format_match_table({"clean": s})


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="one entry per LiDAR proposal"):
        sample_match_counts(_entry([[0, 0], [1, 1]], [[0, 0]], [0], [0.5]), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="camera proposals"):
        sample_match_counts(_entry([[0, 0]], [[0, 0]], [3], [0.5]), np.zeros((0, 2)))


def _brute(lidar, camera, match, gt, radius):
    """The same statistics by plain loops."""

    def on(p):
        best, bd = -1, math.inf
        for g, q in enumerate(gt):
            d = math.dist(p, q)
            if d < bd:
                best, bd = g, d
        return best if bd <= radius else -1

    lo, co = [on(p) for p in lidar], [on(p) for p in camera]
    matched = [i for i, m in enumerate(match) if m >= 0]
    nearest = (
        [min(range(len(camera)), key=lambda j, p=p: math.dist(p, camera[j])) for p in lidar] if camera else []
    )
    on_obj = [i for i in matched if lo[i] >= 0]
    return {
        "lidar_recall": len({g for g in lo if g >= 0}) / len(gt) if gt else math.nan,
        "camera_recall": len({g for g in co if g >= 0}) / len(gt) if gt else math.nan,
        "matched": len(matched) / len(lidar),
        "match_is_nearest": sum(match[i] == nearest[i] for i in matched) / len(matched)
        if matched
        else math.nan,
        "same_place": sum(co[match[i]] == lo[i] for i in on_obj) / len(on_obj) if on_obj else math.nan,
        "same_object_matched": sum(co[match[i]] == lo[i] for i in on_obj) / len(on_obj)
        if on_obj
        else math.nan,
        "match_distance_m": float(np.median([math.dist(lidar[i], camera[match[i]]) for i in matched]))
        if matched
        else math.nan,
    }


# Integer coordinates on a coarse grid make exact ties likely; ties between two GT objects or two
# camera proposals are broken the same way (the first) by both implementations.
point = st.tuples(st.integers(-6, 6), st.integers(-6, 6)).map(lambda p: (float(p[0]), float(p[1])))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(point, min_size=1, max_size=8),
    st.lists(point, min_size=0, max_size=8),
    st.lists(point, min_size=0, max_size=6),
    st.data(),
    st.sampled_from([0.5, 2.0, 4.0]),
)
def test_matches_brute_force(lidar, camera, gt, data, radius):
    match = data.draw(st.lists(st.integers(-1, len(camera) - 1), min_size=len(lidar), max_size=len(lidar)))
    sim = [0.5] * len(lidar)
    e = _entry(lidar, camera if camera else np.zeros((0, 2)), match, sim)
    got = summarize([sample_match_counts(e, np.asarray(gt, dtype=np.float64).reshape(-1, 2), radius)])
    want = _brute(lidar, camera, match, gt, radius)
    for key, v in want.items():
        if math.isnan(v):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(v), key


def test_identity_follows_the_counterparts_not_the_true_centres():
    """Under misalignment a candidate holds an object where the camera branch put it: the
    counterpart, not the object's true place. Hand-computed: one object at (0, 0) whose
    counterpart is at (6, 0); one LiDAR proposal on it with three offset candidates."""
    gt = np.array([[0.0, 0.0]])
    cp = np.array([[6.0, 0.0]])
    cand = np.array([[[0.0, 0.0], [5.5, 0.5], [12.0, 0.0]]])
    for slot, same, place in ((0, 0.0, 1.0), (1, 1.0, 0.0), (2, 0.0, 0.0), (-1, 0.0, math.nan)):
        e = {
            "lidar_boxes": np.array([[0.2, 0.0]]),
            "candidate_xy": cand,
            "match_slot": np.array([slot]),
            "similarity": np.array([0.7 if slot >= 0 else 0.0]),
        }
        s = summarize([sample_match_counts(e, gt, 2.0, cp)])
        assert s["targets"] == 1 and s["candidate_recall"] == 1.0
        assert s["same_object"] == same, slot
        # The geometric rule says the opposite for the undisplaced candidate.
        assert s["same_place"] == place or (math.isnan(place) and math.isnan(s["same_place"])), slot
    # An unknown counterpart (NaN) takes the proposal out of the targets.
    e = {
        "lidar_boxes": np.array([[0.2, 0.0]]),
        "candidate_xy": cand,
        "match_slot": np.array([1]),
        "similarity": np.array([0.7]),
    }
    s = summarize([sample_match_counts(e, gt, 2.0, np.full((1, 2), np.nan))])
    assert s["targets"] == 0 and math.isnan(s["candidate_recall"]) and math.isnan(s["same_object"])


def _brute_identity(lidar, cands, slots, gt, cp, radius):
    def nearest(p, pts):
        best, bd = -1, math.inf
        for g, q in enumerate(pts):
            if not all(math.isfinite(v) for v in q) or not all(math.isfinite(v) for v in p):
                continue
            d = math.dist(p, q)
            if d < bd:
                best, bd = g, d
        return best if bd <= radius else -1

    targets = [
        i
        for i, p in enumerate(lidar)
        if nearest(p, gt) >= 0 and all(math.isfinite(v) for v in cp[nearest(p, gt)])
    ]
    hit = [i for i in targets if any(nearest(c, cp) == nearest(lidar[i], gt) for c in cands[i])]
    same = [i for i in targets if slots[i] >= 0 and nearest(cands[i][slots[i]], cp) == nearest(lidar[i], gt)]
    matched = [i for i in targets if slots[i] >= 0]
    return {
        "candidate_recall": len(hit) / len(targets) if targets else math.nan,
        "same_object": len(same) / len(targets) if targets else math.nan,
        "same_object_matched": len(same) / len(matched) if matched else math.nan,
    }


@settings(max_examples=100, deadline=None)
@given(
    st.lists(point, min_size=1, max_size=6),
    st.lists(st.tuples(point, point), min_size=0, max_size=5),
    st.data(),
    st.sampled_from([1.0, 2.0]),
)
def test_identity_statistics_brute_force(lidar, gt_pairs, data, radius):
    gt = [g for g, _ in gt_pairs]
    cp = [c if data.draw(st.booleans()) else (math.nan, math.nan) for _, c in gt_pairs]
    k = data.draw(st.integers(1, 4))
    cands = [data.draw(st.lists(point, min_size=k, max_size=k)) for _ in lidar]
    slots = [data.draw(st.integers(-1, k - 1)) for _ in lidar]
    e = {
        "lidar_boxes": np.asarray(lidar),
        "candidate_xy": np.asarray(cands, dtype=np.float64),
        "match_slot": np.asarray(slots),
        "similarity": np.full(len(lidar), 0.5),
    }
    got = summarize(
        [
            sample_match_counts(
                e,
                np.asarray(gt, dtype=np.float64).reshape(-1, 2),
                radius,
                np.asarray(cp, dtype=np.float64).reshape(-1, 2),
            )
        ]
    )
    want = _brute_identity(lidar, cands, slots, gt, cp, radius)
    for key, v in want.items():
        if math.isnan(v):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(v), key
