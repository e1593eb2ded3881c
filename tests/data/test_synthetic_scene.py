"""Scenes: continuous-time motion, the road frame, placement and the world state behind labels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.classes import ATTRIBUTE_TO_ID, CLASS_TO_ID, CLASSES, NO_ATTRIBUTE
from contrastalign.config.world import WorldConfig
from contrastalign.data.synthetic.motion import ctrv_pose, ctrv_velocity
from contrastalign.data.synthetic.primitives import SPHERE
from contrastalign.data.synthetic.road import Road
from contrastalign.data.synthetic.scene import EGO_FOOTPRINT
from contrastalign.data.synthetic.world import SyntheticWorld

CFG = WorldConfig()


@pytest.fixture(scope="module")
def world():
    return SyntheticWorld(CFG, (32, 88))


@pytest.fixture(scope="module")
def scenes(world):
    return [world.scene(0, "train", i) for i in range(24)]


# ---------------------------------------------------------------- motion and the road frame
@settings(max_examples=100, deadline=None)
@given(
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-np.pi, np.pi),
    st.floats(0, 15),
    st.floats(-1, 1),
    st.floats(-2, 5),
)
def test_ctrv_position_derivative_is_the_velocity(x0, y0, th0, v, w, t):
    state = np.array([[x0, y0, th0, v, w]])
    h = 1e-5
    xa, ya, _ = ctrv_pose(state, t - h)
    xb, yb, _ = ctrv_pose(state, t + h)
    numeric = np.array([(xb - xa)[0], (yb - ya)[0]]) / (2 * h)
    np.testing.assert_allclose(numeric, ctrv_velocity(state, t)[0], atol=1e-4)
    _, _, yaw = ctrv_pose(state, t)
    assert yaw[0] == pytest.approx(th0 + w * t)


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.01, 0.01), st.floats(-150, 150), st.floats(-30, 30))
def test_frenet_round_trip(kappa, s, d):
    road = Road(kappa=kappa, lanes=2, lane_width=3.5, parking_width=2.5, sidewalk_width=3.5)
    xy, heading = road.point(s, d)
    s2, d2 = road.frenet(xy)
    assert s2 == pytest.approx(s, abs=1e-6) and d2 == pytest.approx(d, abs=1e-6)
    # The heading is the direction of the centreline: moving along s at d = 0.
    ahead, _ = road.point(s + 1e-4, 0.0)
    here, _ = road.point(s, 0.0)
    step = (ahead - here) / 1e-4
    np.testing.assert_allclose(step, [np.cos(heading), np.sin(heading)], atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.006, 0.006), st.floats(-100, 100), st.floats(-8, 8), st.floats(0.5, 15), st.booleans())
def test_lane_following_track_keeps_its_lateral_offset(kappa, s0, d, v, forward):
    road = Road(kappa=kappa, lanes=2, lane_width=3.5, parking_width=2.5, sidewalk_width=3.5)
    xy, heading = road.point(s0, d)
    k = float(road.lane_curvature(d))
    state = np.array([[xy[0], xy[1], heading + (0 if forward else np.pi), v, v * k if forward else -v * k]])
    for t in (-1.0, 0.5, 2.0, 4.0):
        x, y, _ = ctrv_pose(state, t)
        s, dd = road.frenet(np.array([x[0], y[0]]))
        assert dd == pytest.approx(d, abs=1e-6)
        # Off the centreline the arc length runs faster or slower by 1 / (1 - kappa d).
        ds = v * t / (1 - kappa * d)
        assert s == pytest.approx(s0 + (ds if forward else -ds), abs=1e-6)


# ---------------------------------------------------------------- placement
def _footprints(boxes):
    out = []
    for b in boxes:
        c, s = np.cos(b[6]), np.sin(b[6])
        local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * (b[3:5] / 2)
        out.append(shapely.Polygon(local @ np.array([[c, s], [-s, c]]) + b[:2]))
    return out


def test_footprints_never_overlap_over_the_lag_window(scenes):
    for scene in scenes[:10]:
        times = np.arange(-CFG.max_lag_s, scene.keyframe_time(scene.frames - 1) + 1e-9, 0.05)
        for t in times:
            boxes = scene.boxes_world(t)
            ego = scene.ego2global(t)
            ego_box = np.array(
                [
                    [
                        *(ego[:2, :2] @ [EGO_FOOTPRINT[0], 0] + ego[:2, 3]),
                        0,
                        EGO_FOOTPRINT[1],
                        EGO_FOOTPRINT[2],
                        1,
                        np.arctan2(ego[1, 0], ego[0, 0]),
                    ]
                ]
            )
            polys = _footprints(np.concatenate([boxes[:, :7], ego_box]))
            tree = shapely.STRtree(polys)
            pairs = tree.query(polys, predicate="intersects")
            clashes = [(int(a), int(b)) for a, b in pairs.T if a < b]
            assert not clashes, f"{scene.name} at t={t:.2f}: footprints {clashes} overlap"


def test_class_frequencies_and_sizes_are_nuscenes_like(world):
    counts = np.zeros(len(CLASSES))
    sizes = {c: [] for c in CLASSES}
    for i in range(40):
        scene = world.scene(7, "train", i)
        t = scene.keyframe_time(0)
        gt = world.ground_truth(scene, t, scene.ego2global(t) @ world.rig.lidar2ego)
        counts += np.bincount(gt.labels, minlength=len(CLASSES))
        for label, size in zip(scene.labels, scene.sizes):
            if CLASSES[label] not in ("bicycle", "motorcycle"):  # their height depends on the rider
                sizes[CLASSES[label]].append(size)
    share = counts / counts.sum()
    c = {name: share[i] for i, name in enumerate(CLASSES)}
    assert c["car"] == max(share) and c["car"] > 0.3
    rare = ("truck", "bus", "trailer", "construction_vehicle", "motorcycle", "bicycle")
    for common in ("pedestrian", "barrier", "traffic_cone"):
        assert c[common] > 0.03
        assert all(c[common] > c[r] for r in rare if r != "truck"), (common, c)
    assert c["truck"] > c["bus"] and all(c[r] < 0.12 for r in rare)
    for name, got in sizes.items():
        if got:
            np.testing.assert_allclose(np.mean(got, 0), CFG.classes[name].size, rtol=0.12, err_msg=name)


def test_class_frequency_power_zero_flattens_the_mix():
    cfg = dataclasses.replace(CFG, class_frequency_power=0.0)
    w = SyntheticWorld(cfg, (32, 88))
    labels = np.concatenate([w.scene(0, "train", i).labels for i in range(20)])
    share = np.bincount(labels, minlength=10) / len(labels)
    assert share.max() < 0.25 and share.min() > 0.02


def test_attributes_agree_with_the_world_state(scenes):
    vehicles = [CLASS_TO_ID[c] for c in ("car", "truck", "bus", "trailer", "construction_vehicle")]
    cycles = [CLASS_TO_ID["bicycle"], CLASS_TO_ID["motorcycle"]]
    seen = set()
    for scene in scenes:
        for t in (0.0, 1.5):
            speed = np.linalg.norm(scene.boxes_world(t)[:, 7:9], axis=1)
            _, d = scene.road.frenet(scene.boxes_world(t)[:, :2])
            on_crossing = np.zeros(len(d), bool)
            if scene.road.crossing_s is not None:
                _, b = scene.road.crossing_coords(scene.boxes_world(t)[:, :2])
                on_crossing = np.abs(b) <= scene.road.crossing_half_width + 0.5
            for k, (label, attr) in enumerate(zip(scene.labels, scene.attributes)):
                name = (
                    "none"
                    if attr == NO_ATTRIBUTE
                    else [a for a, i in ATTRIBUTE_TO_ID.items() if i == attr][0]
                )
                seen.add(name)
                if label in vehicles:
                    if name == "vehicle.moving":
                        assert speed[k] > 0.5
                    else:
                        assert name in ("vehicle.parked", "vehicle.stopped") and speed[k] == 0
                    if name == "vehicle.stopped":  # in a lane of the main road or the crossing
                        assert abs(d[k]) <= scene.road.half_width + 0.5 or on_crossing[k]
                    if name == "vehicle.parked":  # off the driving lanes
                        assert abs(d[k]) > scene.road.half_width and not on_crossing[k]
                elif label == CLASS_TO_ID["pedestrian"]:
                    assert name == ("pedestrian.moving" if speed[k] > 0.5 else "pedestrian.standing")
                    assert speed[k] > 0.5 or speed[k] == 0
                elif label in cycles:
                    head = np.any((scene.object_prims.owner == k) & (scene.object_prims.kind == SPHERE))
                    assert name == ("cycle.with_rider" if head else "cycle.without_rider")
                    if name == "cycle.without_rider":
                        assert speed[k] == 0
                else:
                    assert name == "none" and speed[k] == 0
    assert {
        "vehicle.moving",
        "vehicle.parked",
        "vehicle.stopped",
        "pedestrian.moving",
        "pedestrian.standing",
    } <= seen


def test_clutter_is_unlabelled_and_static(scenes):
    scene = scenes[0]
    assert (
        len(scene.clutter) > 0 and np.all(scene.clutter.instance == -1) and np.all(scene.clutter.owner == -1)
    )
    a, b = scene.primitives_at(0.0), scene.primitives_at(3.0)
    n = len(scene.object_prims)
    np.testing.assert_array_equal(a.centre[n:], b.centre[n:])


# ---------------------------------------------------------------- determinism and validation
def test_scenes_are_deterministic_and_splits_differ(world):
    a, b = world.scene(5, "train", 3), world.scene(5, "train", 3)
    np.testing.assert_array_equal(a.motion, b.motion)
    np.testing.assert_array_equal(a.object_prims.colour_a, b.object_prims.colour_a)
    assert a.name == b.name
    val = world.scene(5, "val", 3)
    assert val.name != a.name
    assert val.motion.shape != a.motion.shape or not np.allclose(val.motion, a.motion)


def test_world_config_errors_name_the_field():
    classes = dict(CFG.classes)
    classes.pop("bus")
    with pytest.raises(ValueError, match=r"data\.world\.classes.*missing \['bus'\]"):
        SyntheticWorld(dataclasses.replace(CFG, classes=classes), (32, 88)).scene(0, "train", 0)
    bad = dict(CFG.classes)
    bad["car"] = dataclasses.replace(CFG.classes["car"], size=[4.0, -1.0, 1.5])
    with pytest.raises(ValueError, match=r"data\.world\.classes\.car\.size"):
        SyntheticWorld(dataclasses.replace(CFG, classes=bad), (32, 88)).scene(0, "train", 0)
    with pytest.raises(ValueError, match="lidar_elevation_deg"):
        SyntheticWorld(dataclasses.replace(CFG, lidar_elevation_deg=[10.0, -30.0]), (32, 88))
