"""Box conventions: corners, point membership, nuScenes conversions, augmentation transforms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from shapely.geometry import Point, Polygon

from contrastalign.geometry.boxes import (
    aligned_iou_3d,
    bev_corners,
    box_corners,
    count_points_in_boxes,
    lidar_to_nusc,
    nusc_to_lidar,
    points_in_boxes,
    transform_boxes,
    wrap_angle,
)
from contrastalign.geometry.iou import rotated_iou_3d
from contrastalign.geometry.transforms import make_transform, quat_to_matrix, transform_points

SETTINGS = settings(max_examples=150, deadline=None)

coords = st.floats(-60, 60)
sizes = st.floats(0.1, 15)
quats = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1).map(np.array)


@st.composite
def box_arrays(draw, min_size: int = 0, max_size: int = 5) -> np.ndarray:
    n = draw(st.integers(min_size, max_size))
    rows = [
        [draw(coords), draw(coords), draw(st.floats(-3, 3)), draw(sizes), draw(sizes), draw(sizes)]
        + [draw(st.floats(-10, 10)), draw(st.floats(-20, 20)), draw(st.floats(-20, 20))]
        for _ in range(n)
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, 9)


@st.composite
def rigid(draw, level: bool = False) -> np.ndarray:
    if level:
        R = Rotation.from_euler("z", draw(st.floats(-4, 4))).as_matrix()
    else:
        q = draw(quats)
        R = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    return make_transform(R, [draw(st.floats(-2000, 2000)) for _ in range(3)])


def match_sets(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    """Every row of a has a row of b within atol and vice versa (order-free point sets)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    assert d.min(1).max() < atol and d.min(0).max() < atol


def shoelace(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# Corners -----------------------------------------------------------------------------------------


def test_box_corners_hand_built():
    # Heading +y (yaw 90 degrees): l = 4 runs along +y, w = 2 along -x (the box's left), h = 1.
    box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, math.pi / 2, 0.0, 0.0]])
    expected = np.array(
        [
            [0, 4, 3.5],  # front, left, top
            [2, 4, 3.5],  # front, right, top
            [2, 4, 2.5],  # front, right, bottom
            [0, 4, 2.5],  # front, left, bottom
            [0, 0, 3.5],  # back, left, top
            [2, 0, 3.5],
            [2, 0, 2.5],
            [0, 0, 2.5],
        ]
    )
    np.testing.assert_allclose(box_corners(box)[0], expected, atol=1e-12)
    np.testing.assert_allclose(bev_corners(box)[0], [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-12)


def test_corners_of_no_boxes():
    assert box_corners(np.zeros((0, 9))).shape == (0, 8, 3)
    assert bev_corners(np.zeros((0, 7))).shape == (0, 4, 2)


@SETTINGS
@given(boxes=box_arrays(min_size=1))
def test_bev_corners_counter_clockwise_with_area_lw(boxes):
    bev = bev_corners(boxes)
    for b, poly in zip(boxes, bev):
        assert shoelace(poly) == pytest.approx(b[3] * b[4], rel=1e-9)
        # The first corner is front-left: ahead of the centre and to the left of the heading.
        heading = np.array([math.cos(b[6]), math.sin(b[6])])
        rel = poly[0] - b[:2]
        assert rel @ heading == pytest.approx(b[3] / 2, rel=1e-9)
        assert heading[0] * rel[1] - heading[1] * rel[0] == pytest.approx(b[4] / 2, rel=1e-9)
    # The footprint is the top face of the cuboid: front-left, back-left, back-right, front-right.
    np.testing.assert_allclose(bev, box_corners(boxes)[:, [0, 4, 5, 1], :2], atol=1e-9)


@SETTINGS
@given(boxes=box_arrays(min_size=1))
def test_box_corners_geometry(boxes):
    corners = box_corners(boxes)
    for b, c in zip(boxes, corners):
        np.testing.assert_allclose(c.mean(0), b[:3], atol=1e-9)  # gravity centre
        np.testing.assert_allclose(np.linalg.norm(c[0] - c[4]), b[3], rtol=1e-9)  # front - back = l
        np.testing.assert_allclose(np.linalg.norm(c[0] - c[1]), b[4], rtol=1e-9)  # left - right = w
        np.testing.assert_allclose(c[0, 2] - c[3, 2], b[5], rtol=1e-9)  # top - bottom = h
        front = c[:4].mean(0) - b[:3]
        np.testing.assert_allclose(
            front[:2], b[3] / 2 * np.array([math.cos(b[6]), math.sin(b[6])]), atol=1e-9
        )


# Points in boxes --------------------------------------------------------------------------------


def covers_reference(points: np.ndarray, boxes: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Shapely ``covers`` on the BEV footprint plus a z interval test; also returns a mask of
    pairs far enough from the boundary (1e-7 m) that rounding cannot decide them."""
    inside = np.zeros((len(boxes), len(points)), dtype=bool)
    decided = np.zeros_like(inside)
    for i, b in enumerate(boxes):
        grown = b.copy()
        grown[3:6] += 2 * margin
        poly = Polygon(bev_corners(grown[None])[0])
        for k, p in enumerate(points):
            pt = Point(p[0], p[1])
            dz = abs(p[2] - b[2]) - (b[5] / 2 + margin)
            inside[i, k] = poly.covers(pt) and dz <= 0
            decided[i, k] = poly.exterior.distance(pt) > 1e-7 and abs(dz) > 1e-7
    return inside, decided


@SETTINGS
@given(boxes=box_arrays(), seed=st.integers(0, 2**32 - 1), margin=st.sampled_from([0.0, 0.25]))
def test_points_in_boxes_matches_shapely(boxes, seed, margin):
    rng = np.random.default_rng(seed)
    # Points around each box (so many fall inside) and a few anywhere.
    near = [b[:3] + rng.uniform(-1, 1, (15, 3)) * (b[3:6].max() * 0.75 + margin) for b in boxes]
    pts = np.concatenate(near + [rng.uniform(-60, 60, (5, 3))])
    pts = np.concatenate([pts, rng.normal(size=(len(pts), 2))], 1)  # intensity, ring columns
    got = points_in_boxes(pts, boxes, margin=margin)
    ref, decided = covers_reference(pts, boxes, margin)
    assert got.shape == (len(boxes), len(pts)) and got.dtype == bool
    np.testing.assert_array_equal(got[decided], ref[decided])
    np.testing.assert_array_equal(
        count_points_in_boxes(pts, boxes, chunk=2), points_in_boxes(pts, boxes).sum(1)
    )


def test_points_in_boxes_bounds_are_inclusive():
    box = np.array([[0.0, 0.0, 0.0, 2.0, 4.0, 6.0, 0.0, 0.0, 0.0]])
    pts = np.array([[1.0, 2.0, 3.0], [1.0 + 1e-9, 0, 0], [0, -2.0, -3.0], [0, 0, 3.0 + 1e-9]])
    assert points_in_boxes(pts, box)[0].tolist() == [True, False, True, False]
    assert points_in_boxes(np.zeros((0, 3)), box).shape == (1, 0)
    assert points_in_boxes(pts, np.zeros((0, 9))).shape == (0, 4)


# nuScenes conversions -----------------------------------------------------------------------------


def test_nusc_to_lidar_hand_computed():
    # LiDAR turned 90 degrees left in the global frame and placed at (10, 0, 0).
    lidar2global = make_transform(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [10.0, 0.0, 0.0])
    yaw90 = Rotation.from_euler("z", 90, degrees=True).as_quat()[[3, 0, 1, 2]]
    out = nusc_to_lidar([[10.0, 5.0, 1.0]], [[2.0, 4.0, 1.5]], [yaw90], [[0.0, 3.0]], lidar2global)
    # Global (0, 5, 1) from the LiDAR is straight ahead along its +x; global heading +y is LiDAR +x.
    np.testing.assert_allclose(out, [[5.0, 0.0, 1.0, 4.0, 2.0, 1.5, 0.0, 3.0, 0.0]], atol=1e-12)
    back = lidar_to_nusc(out, lidar2global)
    np.testing.assert_allclose(back["translation"], [[10.0, 5.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(back["size"], [[2.0, 4.0, 1.5]])
    np.testing.assert_allclose(back["rotation"], [yaw90], atol=1e-12)
    np.testing.assert_allclose(back["velocity"], [[0.0, 3.0]], atol=1e-12)


@SETTINGS
@given(boxes=box_arrays(), T=rigid())
def test_lidar_to_nusc_places_the_same_cuboid_in_the_global_frame(boxes, T):
    g = lidar_to_nusc(boxes, T)
    assert g["translation"].shape == (len(boxes), 3) and g["rotation"].shape == (len(boxes), 4)
    for k, b in enumerate(boxes):
        # Build the global cuboid from the nuScenes fields alone (scipy rotation, size = w, l, h).
        w, l, h = g["size"][k]
        R = Rotation.from_quat(g["rotation"][k][[1, 2, 3, 0]]).as_matrix()
        local = np.array(
            [[sx * l / 2, sy * w / 2, sz * h / 2] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
        )
        global_corners = local @ R.T + g["translation"][k]
        match_sets(global_corners, transform_points(T, box_corners(b[None])[0]), atol=1e-6)
        # Velocity: the global image of (vx, vy, 0).
        np.testing.assert_allclose(g["velocity"][k], (T[:3, :3] @ [b[7], b[8], 0.0])[:2], atol=1e-9)


@SETTINGS
@given(boxes=box_arrays(), T=rigid())
def test_lidar_nusc_lidar_round_trip(boxes, T):
    g = lidar_to_nusc(boxes, T)
    back = nusc_to_lidar(g["translation"], g["size"], g["rotation"], g["velocity"], T)
    assert back.shape == boxes.shape
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-6)
    np.testing.assert_allclose(wrap_angle(back[:, 6] - boxes[:, 6]), 0.0, atol=1e-9)
    # Velocity is stored as global xy only, so the component along the LiDAR's tilt is lost:
    # v' = v - r (r . v) with r the xy part of the global z axis seen from the LiDAR (row 2 of R).
    r = T[2, :2]
    v = boxes[:, 7:9]
    np.testing.assert_allclose(back[:, 7:9], v - np.outer(v @ r, r), atol=1e-6)
    tilt_sin2 = 1 - T[2, 2] ** 2
    assert np.all(np.linalg.norm(back[:, 7:9] - v, axis=1) <= tilt_sin2 * np.linalg.norm(v, axis=1) + 1e-6)


@SETTINGS
@given(boxes=box_arrays(), T=rigid(level=True))
def test_round_trips_are_exact_for_a_level_lidar(boxes, T):
    g = lidar_to_nusc(boxes, T)
    back = nusc_to_lidar(g["translation"], g["size"], g["rotation"], g["velocity"], T)
    np.testing.assert_allclose(back[:, 7:9], boxes[:, 7:9], atol=1e-9)
    # And from the global side: yaw-only global boxes survive nuScenes -> LiDAR -> nuScenes.
    again = lidar_to_nusc(back, T)
    for key in ("translation", "size", "velocity"):
        np.testing.assert_allclose(again[key], g[key], atol=1e-6)
    dots = np.abs(np.sum(again["rotation"] * g["rotation"], axis=1))  # |<q, q'>| = 1 for one rotation
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_nusc_to_lidar_without_velocity_and_empty():
    T = make_transform(np.eye(3), [1.0, 2.0, 3.0])
    out = nusc_to_lidar([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]], [[1.0, 0, 0, 0]], None, T)
    np.testing.assert_allclose(out, [[0, 0, 0, 2.0, 1.0, 3.0, 0, 0, 0]])
    nan = nusc_to_lidar([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]], [[1.0, 0, 0, 0]], [[np.nan, np.nan]], T)
    assert np.isnan(nan[0, 7:]).all()
    assert nusc_to_lidar(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), None, T).shape == (0, 9)
    empty = lidar_to_nusc(np.zeros((0, 9)), T)
    assert empty["rotation"].shape == (0, 4) and empty["velocity"].shape == (0, 2)


def _lidar_frames(root):
    """(lidar2ego, lidar2global, points, annotations) of each keyframe, read straight from the raw tables."""
    table = {
        n: json.loads((root / "v1.0-mini" / f"{n}.json").read_text())
        for n in ("sample", "sample_data", "calibrated_sensor", "ego_pose", "sensor", "sample_annotation")
    }
    channel = {s["token"]: s["channel"] for s in table["sensor"]}
    calib = {c["token"]: c for c in table["calibrated_sensor"]}
    pose = {e["token"]: e for e in table["ego_pose"]}
    for sample in table["sample"]:
        (sd,) = [
            d
            for d in table["sample_data"]
            if d["sample_token"] == sample["token"]
            and channel[calib[d["calibrated_sensor_token"]]["sensor_token"]] == "LIDAR_TOP"
        ]
        c, e = calib[sd["calibrated_sensor_token"]], pose[sd["ego_pose_token"]]
        lidar2ego = make_transform(quat_to_matrix(c["rotation"]), c["translation"])
        ego2global = make_transform(quat_to_matrix(e["rotation"]), e["translation"])
        points = np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)
        anns = [a for a in table["sample_annotation"] if a["sample_token"] == sample["token"]]
        yield lidar2ego, ego2global @ lidar2ego, points, anns


def test_real_nuscenes_boxes_contain_their_lidar_points(nusc_mini2):
    # The dataset README: the devkit's points_in_box matches num_lidar_pts for 88% / 86% of the
    # boxes and is within max(2, 10%) for all; the same must hold after our conversion.
    for lidar2ego, lidar2global, points, anns in _lidar_frames(nusc_mini2):
        # LIDAR_TOP is a quarter turn from the ego frame: its +y is forward (ego +x), +x is right.
        np.testing.assert_allclose(lidar2ego[:3, :3] @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], atol=0.03)
        np.testing.assert_allclose(lidar2ego[:3, :3] @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=0.03)
        boxes = nusc_to_lidar(
            [a["translation"] for a in anns],
            [a["size"] for a in anns],
            [a["rotation"] for a in anns],
            None,
            lidar2global,
        )
        counted = count_points_in_boxes(points, boxes)
        expected = np.array([a["num_lidar_pts"] for a in anns])
        assert np.mean(counted == expected) >= 0.85
        assert np.all(np.abs(counted - expected) <= np.maximum(2, 0.1 * expected))


# Augmentation transforms --------------------------------------------------------------------------


@st.composite
def similarity(draw) -> np.ndarray:
    a = draw(st.floats(-math.pi, math.pi))
    s = draw(st.floats(0.5, 2.0))
    F = np.diag(draw(st.sampled_from([(1, 1, 1), (1, -1, 1), (-1, 1, 1)]))).astype(np.float64)
    R = Rotation.from_euler("z", a).as_matrix()
    return make_transform(s * R @ F, [draw(st.floats(-5, 5)) for _ in range(3)])


@SETTINGS
@given(boxes=box_arrays(min_size=1), T=similarity())
def test_transform_boxes_moves_corners_and_heading_with_the_points(boxes, T):
    out = transform_boxes(boxes, T)
    new_corners, moved = box_corners(out), np.stack([transform_points(T, c) for c in box_corners(boxes)])
    for a, b in zip(new_corners, moved):
        match_sets(a, b, atol=1e-6)
    # The front face stays the front face (corners 0-3 face forward), which pins the yaw.
    np.testing.assert_allclose(new_corners[:, :4].mean(1), moved[:, :4].mean(1), atol=1e-6)
    # Velocity: the transformed box after dt is the transformed moving box after dt.
    dt = 0.5
    later = boxes[:, :3] + dt * np.concatenate([boxes[:, 7:9], np.zeros((len(boxes), 1))], 1)
    np.testing.assert_allclose(out[:, :2] + dt * out[:, 7:9], transform_points(T, later)[:, :2], atol=1e-6)


def test_transform_boxes_hand_computed_flip():
    # Mirror in y (the BEVFusion horizontal flip): yaw -> -yaw, vy -> -vy.
    box = np.array([[1.0, 2.0, 0.5, 4.0, 2.0, 1.5, 0.3, 1.0, 2.0]])
    out = transform_boxes(box, np.diag([1.0, -1.0, 1.0, 1.0]))
    np.testing.assert_allclose(out, [[1.0, -2.0, 0.5, 4.0, 2.0, 1.5, -0.3, 1.0, -2.0]], atol=1e-12)
    # Mirror in x: yaw -> pi - yaw.
    out = transform_boxes(box, np.diag([-1.0, 1.0, 1.0, 1.0]))
    np.testing.assert_allclose(out, [[-1.0, 2.0, 0.5, 4.0, 2.0, 1.5, math.pi - 0.3, -1.0, 2.0]], atol=1e-12)


def test_transform_boxes_refuses_what_a_box_cannot_follow():
    box = np.zeros((1, 9))
    box[0, 3:6] = 1.0
    tilt = make_transform(Rotation.from_euler("x", 10, degrees=True).as_matrix(), [0, 0, 0])
    with pytest.raises(ValueError, match="rotation about z, uniform scale"):
        transform_boxes(box, tilt)
    with pytest.raises(ValueError, match="rotation about z, uniform scale"):
        transform_boxes(box, np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        transform_boxes(box, np.eye(3))


# IoU of aligned boxes, wrap_angle ----------------------------------------------------------------


def test_aligned_iou_3d_hand_computed():
    np.testing.assert_allclose(aligned_iou_3d([2.0, 2, 2], [1.0, 1, 1]), 1 / 8)
    np.testing.assert_allclose(aligned_iou_3d([1.0, 2, 3], [1.0, 2, 3]), 1.0)
    # min sizes 1 x 1 x 1, volumes 2 and 2: 1 / 3.
    np.testing.assert_allclose(aligned_iou_3d([2.0, 1, 1], [1.0, 2, 1]), 1 / 3)
    np.testing.assert_allclose(
        aligned_iou_3d([[2.0, 1, 1], [1.0, 1, 1]], [[1.0, 2, 1], [1.0, 1, 2]]), [1 / 3, 1 / 2]
    )
    with pytest.raises(ValueError, match="positive sizes"):
        aligned_iou_3d([0.0, 1, 1], [1.0, 1, 1])


@SETTINGS
@given(a=st.tuples(sizes, sizes, sizes), b=st.tuples(sizes, sizes, sizes), yaw=st.floats(-4, 4))
def test_aligned_iou_3d_equals_rotated_iou_of_co_centred_boxes(a, b, yaw):
    ba = torch.tensor([[1.0, -2.0, 0.3, *a, yaw]], dtype=torch.float64)
    bb = torch.tensor([[1.0, -2.0, 0.3, *b, yaw]], dtype=torch.float64)
    assert aligned_iou_3d(a, b) == pytest.approx(rotated_iou_3d(ba, bb).item(), abs=1e-9)


@SETTINGS
@given(a=st.floats(-1e3, 1e3), period=st.sampled_from([2 * math.pi, math.pi]))
def test_wrap_angle(a, period):
    w = float(wrap_angle(a, period))
    assert -period / 2 <= w < period / 2
    assert math.remainder(w - a, period) == pytest.approx(0.0, abs=1e-9)
