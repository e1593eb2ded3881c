"""Rendered samples: ground truth, camera/LiDAR consistency, determinism and temporal lag."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import shapely

from contrastalign.config.world import WorldConfig
from contrastalign.data.synthetic import SyntheticSource

H, W = 64, 176


def _cfg(**world):
    return dict(
        seed=11,
        num_train=24,
        num_val=8,
        image_height=H,
        image_width=W,
        cache_dir=None,
        world=WorldConfig(**world),
    )


@pytest.fixture(scope="module")
def source():
    return SyntheticSource(_cfg(), "train")


def _project(sample, cam, pts_lidar):
    """LiDAR-frame (N, 3) points -> pixel (u, v) and depth in camera ``cam`` (OpenCV pinhole)."""
    T = np.linalg.inv(sample.cam2lidar[cam])
    pc = pts_lidar @ T[:3, :3].T + T[:3, 3]
    K = sample.intrinsics[cam]
    z = pc[:, 2]
    u = K[0, 0] * pc[:, 0] / z + K[0, 1] * pc[:, 1] / z + K[0, 2]
    v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    return u, v, z


def _resolved(sample, cam, k, z):
    """True if the thinnest part of box k (taken as 0.3 of its smaller width) spans >= 2 pixels,
    so that the pixel nearest to the projected centre must see it unless it is occluded."""
    K = sample.intrinsics[cam]
    core = 0.3 * min(sample.boxes[k, 3], sample.boxes[k, 4])
    return min(K[0, 0], K[1, 1]) * core / z >= 2.0


def test_projected_box_centres_land_on_their_objects(source):
    hits = misses_occluded = 0
    for index in (2, 6, 10, 14, 18, 22):
        sample = source[index]
        cams = source.render_frame(index, lidar=False).cameras
        for cam in range(6):
            u, v, z = _project(sample, cam, sample.boxes[:, :3])
            col, row = np.round(u).astype(int), np.round(v).astype(int)
            visible = (z > 0.5) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
            for k in np.flatnonzero(visible):
                if not _resolved(sample, cam, k, z[k]):
                    continue
                seen = cams.instance[cam, row[k], col[k]]
                if seen == sample.instance_ids[k]:
                    hits += 1
                else:  # then something nearer than the centre covers that pixel
                    assert cams.depth[cam, row[k], col[k]] < z[k], (index, cam, k)
                    misses_occluded += 1
    assert hits >= 25 and hits > misses_occluded, (hits, misses_occluded)


def test_num_lidar_pts_matches_a_shapely_count(source):
    for index in (1, 13):
        s = source[index]
        assert len(s.boxes) > 5
        x, y, z = (s.points[:, i].astype(np.float64) for i in range(3))
        for k, b in enumerate(s.boxes):
            c, sn = np.cos(b[6]), np.sin(b[6])
            local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * (b[3:5] / 2)
            poly = shapely.Polygon(local @ np.array([[c, sn], [-sn, c]]) + b[:2])
            inside = shapely.intersects_xy(poly, x, y) & (np.abs(z - b[2]) <= b[5] / 2)
            assert s.num_lidar_pts[k] == int(inside.sum()), k
        assert s.num_lidar_pts.sum() > 100
        # 0-point boxes stay in the Sample (the evaluation drops them, as nuScenes does).
        assert len(s.num_lidar_pts) == len(s.boxes)


def test_sample_fields(source):
    s = source[5]
    scene = source.scene_of(5)
    assert s.scene == scene.name and s.timestamp == scene.timestamp_us(scene.keyframe_time(5))
    assert np.all(s.cam_timestamps == s.timestamp)
    assert s.images.shape == (6, H, W, 3) and s.images.dtype == np.uint8
    # Boxes lie within the radius of the ego; ego2global is the scene's pose.
    assert np.all(np.hypot(*(s.boxes[:, :2] - s.ego_xy).T) < source.world_cfg.radius_m)
    np.testing.assert_allclose(s.ego2global, scene.ego2global(scene.keyframe_time(5)))
    # Velocity: ground-relative, in the LiDAR frame. Finite differences of the world boxes,
    # rotated into the LiDAR frame, must agree.
    t, h = scene.keyframe_time(5), 1e-4
    world_v = (scene.boxes_world(t + h)[:, :2] - scene.boxes_world(t - h)[:, :2]) / (2 * h)
    R = np.linalg.inv(s.lidar2global)[:3, :3]
    ids = list(scene.instance_ids)
    for k, inst in enumerate(s.instance_ids):
        v3 = R @ np.array([*world_v[ids.index(inst)], 0.0])
        np.testing.assert_allclose(s.boxes[k, 7:9], v3[:2], atol=1e-4)
    # Box z is the gravity centre: half the height above the ground plane.
    g = s.lidar2global
    centres_world = s.boxes[:, :3] @ g[:3, :3].T + g[:3, 3]
    np.testing.assert_allclose(centres_world[:, 2], s.boxes[:, 5] / 2, atol=1e-9)


def test_same_key_same_arrays_other_keys_differ():
    a, b = SyntheticSource(_cfg(), "train"), SyntheticSource(_cfg(), "train")
    sa, sb = a[3], b[3]
    for name in ("points", "images", "boxes", "labels", "num_lidar_pts", "instance_ids", "ego2global"):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name), err_msg=name)
    assert sa.token == sb.token
    other_index, other_split = a[4], SyntheticSource(_cfg(), "val")[3]
    other_seed = SyntheticSource({**_cfg(), "seed": 12}, "train")[3]
    for other in (other_index, other_split, other_seed):
        assert other.token != sa.token
        assert other.points.shape != sa.points.shape or not np.array_equal(other.points, sa.points)
        assert not np.array_equal(other.images, sa.images)
    assert other_split.scene != sa.scene


@pytest.fixture(scope="module")
def static_ego():
    return SyntheticSource(_cfg(ego_stopped_fraction=1.0), "train")


def _movers(sample, min_points=25, min_speed=3.0):
    speed = np.hypot(sample.boxes[:, 7], sample.boxes[:, 8])
    return np.flatnonzero((sample.num_lidar_pts >= min_points) & (speed >= min_speed))


def _points_in(points, box, margin):
    b = box.copy()
    b[3:6] += 2 * margin
    d = points[:, :3] - b[:3]
    c, s = np.cos(b[6]), np.sin(b[6])
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(lx) <= b[3] / 2) & (np.abs(ly) <= b[4] / 2) & (np.abs(d[:, 2]) <= b[5] / 2)


def _containing_shifts(points, box, direction, shifts, margin=0.1):
    """The shifts d (along ``direction``) for which the BEV footprint of box + d * direction
    contains every point. BEV only: the nuScenes LiDAR is pitched ~1.4 deg, so the ground's
    height in the LiDAR frame changes along a moved box's path."""
    ok = []
    for d in shifts:
        b = box.copy()
        b[:2] += d * direction
        b[5] = 100.0
        ok.append(_points_in(points, b, margin).all())
    return shifts[np.array(ok, dtype=bool)]


def test_lagged_lidar_shows_objects_where_they_were(static_ego):
    """An object moving at v appears displaced by v * lag in the lagged sweep.

    The object's points are those the renderer attributes to it. The shifts of its keyframe box
    along the motion that still contain all of them form an interval; it must hold v * lag (to
    within a 0.8 m BEV cell) and, because the object moved more than its own length, not 0."""
    lag = 1.0
    checked = 0
    for index in range(0, 24, 4):
        key = static_ego[index]
        lagged = static_ego.lagged(index, lag, "lidar")
        for name in ("boxes", "labels", "num_lidar_pts", "cam2lidar", "intrinsics", "ego2global", "images"):
            np.testing.assert_array_equal(getattr(lagged, name), getattr(key, name), err_msg=name)
        lidar = static_ego.render_frame(index, lag_s=lag, cameras=False).lidar
        np.testing.assert_array_equal(lidar.points, lagged.points)
        speed = np.hypot(key.boxes[:, 7], key.boxes[:, 8])
        for k in np.flatnonzero(speed * lag > key.boxes[:, 3] + 0.5):
            pts = lagged.points[lidar.instance == key.instance_ids[k]]
            if len(pts) < 10:
                continue  # occluded or out of range a second earlier
            back = -key.boxes[k, 7:9] / speed[k]
            shifts = np.arange(-1.0, speed[k] * lag + key.boxes[k, 3] + 1.0, 0.05)
            good = _containing_shifts(pts, key.boxes[k], back, shifts)
            assert len(good) and good.min() - 0.8 <= speed[k] * lag <= good.max() + 0.8, (index, k)
            assert good.min() > 0.0, (index, k, good.min())
            if good.max() - good.min() < 1.6:
                assert abs((good.max() + good.min()) / 2 - speed[k] * lag) < 0.8
            checked += 1
    assert checked >= 5, checked


def test_lagged_camera_shows_objects_where_they_were(static_ego):
    lag = 0.5
    checked = 0
    for index in range(0, 24, 3):
        key = static_ego[index]
        lagged = static_ego.lagged(index, lag, "camera")
        np.testing.assert_array_equal(lagged.points, key.points)
        # Nothing tells the model about the lag: timestamps stay the keyframe's.
        np.testing.assert_array_equal(lagged.cam_timestamps, key.cam_timestamps)
        fr = static_ego.render_frame(index, lag_s=lag, lidar=False)
        np.testing.assert_array_equal(lagged.images, fr.cameras.images)
        for k in _movers(key, min_points=10):
            earlier = key.boxes[k, :3].copy()
            earlier[:2] -= key.boxes[k, 7:9] * lag
            for cam in range(6):
                u, v, z = _project(key, cam, earlier[None])
                col, row = int(np.round(u[0])), int(np.round(v[0]))
                if z[0] > 0.5 and 0 <= col < W and 0 <= row < H and _resolved(key, cam, k, z[0]):
                    seen = fr.cameras.instance[cam, row, col]
                    if seen == key.instance_ids[k]:
                        checked += 1
                    else:
                        assert fr.cameras.depth[cam, row, col] < z[0]
    assert checked >= 3


def test_lag_arguments_are_checked(source):
    with pytest.raises(ValueError, match="modality"):
        source.lagged(0, 0.1, "radar")
    with pytest.raises(ValueError, match="max_lag_s"):
        source.lagged(0, 5.0, "camera")
    with pytest.raises(ValueError, match=">= 0"):
        source.lagged(0, -0.1, "lidar")
    np.testing.assert_array_equal(source.lagged(0, 0.0, "lidar").points, source[0].points)


def test_night_is_darker_and_noisier():
    day = SyntheticSource(_cfg(night_fraction=0.0), "train")[0]
    night = SyntheticSource(_cfg(night_fraction=1.0), "train")[0]
    assert not day.night and night.night
    assert night.images.mean() < 0.5 * day.images.mean()

    # Sensor noise: the difference between horizontally adjacent sky pixels at the top rows.
    def noise(img):
        top = img[:, :3].astype(np.float64)
        return np.std(np.diff(top, axis=2))

    assert noise(night.images) > noise(day.images)


def test_dark_instances_return_fewer_points():
    base = dict(night_fraction=0.0, lidar_range_dropout=0.0)
    classes = {k: dataclasses.replace(v, dark_fraction=0.0) for k, v in WorldConfig().classes.items()}
    dark_classes = {k: dataclasses.replace(v, dark_fraction=1.0) for k, v in classes.items()}
    bright = SyntheticSource(_cfg(classes=classes, **base), "train")
    dark = SyntheticSource(_cfg(classes=dark_classes, **base), "train")
    b, d = bright.render_frame(0, cameras=False).lidar, dark.render_frame(0, cameras=False).lidar
    frac_b = (b.instance >= 0).mean()
    frac_d = (d.instance >= 0).mean()
    assert frac_d < 0.75 * frac_b
