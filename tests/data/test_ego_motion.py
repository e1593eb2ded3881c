"""Ego motion: ``Sample.ego_times`` / ``ego_poses``, ``data/ego_motion.py`` and its torch twin in
``data/collate.py``, and ``true_cam_lag_s``.

References, none of them the implementation: the synthetic scene's closed-form
``ego2global(t)`` and its render buffers (depth, instance ids); the nuScenes ego_pose and
calibrated_sensor tables read with json and turned into matrices by SciPy; the sweep dataset's
own builder (``devkit_reference/synthetic_nuscenes.py``, its closed-form ego pose and chains);
SciPy's rotations for hand-built constant-velocity, constant-rotation-rate tracks.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import make_sample
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contrastalign.classes import CAMERAS
from contrastalign.config.world import WorldConfig
from contrastalign.data.collate import Batch, collate, interpolate_motion, motion_lag_correction
from contrastalign.data.ego_motion import (
    camera_lag_correction,
    interpolate_poses,
    lag_correction_arrays,
    lidar_motion,
    lidar_motion_arrays,
)
from contrastalign.data.nuscenes import NuScenesSource
from contrastalign.data.sample import SampleError
from contrastalign.data.synthetic import SyntheticSource
from contrastalign.geometry.boxes import points_in_boxes

HERE = Path(__file__).parent / "devkit_reference"


def _cfg(**kw):
    base = dict(
        seed=2, num_train=40, num_val=1, image_height=32, image_width=88, cache_dir=None, world=WorldConfig()
    )
    base.update(kw)
    return base


@pytest.fixture(scope="module")
def src() -> SyntheticSource:
    return SyntheticSource(_cfg(), "train")


def _rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _inv(T) -> np.ndarray:
    return np.linalg.inv(T)


def _angle(Ra, Rb) -> float:
    """Geodesic distance (rad) between two rotations, by SciPy."""
    return float(Rotation.from_matrix(Ra.T @ Rb).magnitude())


def _keyframe_lidar(src, i):
    """(scene, t, lidar2global at t) of synthetic sample i, from the scene itself."""
    scene = src.scene_of(i)
    t = scene.keyframe_time(src.locate(i)[1])
    return scene, t, scene.ego2global(t) @ src.world.rig.lidar2ego


# ----------------------------------------------------------------------------- synthetic world
# Samples 8..39: moving egos (scene 0's ego stands still); 33 turns fastest (ω = -0.03 rad/s).
MOVING = (9, 17, 33, 39)


@pytest.mark.parametrize("i", (0, *MOVING))
def test_synthetic_carries_the_scene_ego_track_at_20_hz(src, i):
    s = src[i]
    scene, t, l2g = _keyframe_lidar(src, i)
    k = np.arange(20, -1, -1)  # max_lag_s = 1.0 s at 20 Hz, the keyframe last
    np.testing.assert_array_equal(s.ego_times, s.timestamp - 50_000 * k)
    assert s.ego_times.dtype == np.int64 and s.ego_poses.shape == (21, 4, 4)
    for j, kk in enumerate(k):
        E = scene.ego2global(t - 0.05 * kk)
        np.testing.assert_allclose(s.ego_poses[j], E, atol=1e-12)
        direct = _inv(l2g) @ E @ src.world.rig.lidar2ego
        np.testing.assert_allclose(lidar_motion(s, s.ego_times[j]), direct, atol=1e-9)
    np.testing.assert_allclose(lidar_motion(s, s.timestamp), np.eye(4), atol=1e-12)
    if i in MOVING:  # the test means something: the ego moved over the second
        assert np.linalg.norm(s.ego_poses[0, :3, 3] - s.ego_poses[-1, :3, 3]) > 1.0


@pytest.mark.parametrize("i", MOVING)
def test_synthetic_motion_between_and_just_outside_the_knots_is_the_closed_form(src, i):
    s = src[i]
    scene, t, l2g = _keyframe_lidar(src, i)
    rng = np.random.default_rng(i)
    # Between knots, and extrapolated 25 ms past either end (constant velocity and yaw rate).
    dts = np.r_[rng.uniform(-1.0, 0.0, 40), -1.025, 0.025]
    M = lidar_motion(s, s.timestamp + dts * 1e6)  # vectorised over t
    assert M.shape == (len(dts), 4, 4)
    for dt, m in zip(dts, M):
        ref = _inv(l2g) @ scene.ego2global(t + dt) @ src.world.rig.lidar2ego
        assert np.linalg.norm(m[:3, 3] - ref[:3, 3]) < 1e-3, dt
        assert _angle(m[:3, :3], ref[:3, :3]) < 1e-4, dt


@pytest.mark.parametrize("i", MOVING[1:])
@pytest.mark.parametrize("lag", [0.1, 0.25, 0.5, 1.0])
def test_lagged_synthetic_camera_pose_is_the_scene_pose_at_the_capture_time(src, i, lag):
    s = src.lagged(i, lag, "camera")
    np.testing.assert_array_equal(s.true_cam_lag_s, np.full(6, lag))
    scene, t, l2g = _keyframe_lidar(src, i)
    rig = src.world.rig
    for c in range(6):
        truth = _inv(l2g) @ scene.ego2global(t - lag) @ rig.lidar2ego @ rig.cam2lidar[c]
        np.testing.assert_allclose(camera_lag_correction(s, c, lag) @ s.cam2lidar[c], truth, atol=1e-6)
    # Vectorised over lags, and the ego poses are the keyframe's (the lag is not revealed).
    assert camera_lag_correction(s, 0, np.array([0.1, 0.2, 0.3])).shape == (3, 4, 4)
    key = src[i]
    np.testing.assert_array_equal(s.ego_times, key.ego_times)
    np.testing.assert_array_equal(s.ego_poses, key.ego_poses)


def test_lagged_synthetic_camera_between_knots_within_a_millimetre(src):
    i, lag = 33, 0.137
    s = src.lagged(i, lag, "camera")
    scene, t, l2g = _keyframe_lidar(src, i)
    rig = src.world.rig
    truth = _inv(l2g) @ scene.ego2global(t - lag) @ rig.lidar2ego @ rig.cam2lidar[0]
    got = camera_lag_correction(s, 0, lag) @ s.cam2lidar[0]
    assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 1e-3 and _angle(got[:3, :3], truth[:3, :3]) < 1e-4


def test_true_cam_lag_is_only_set_for_a_lagged_camera(src):
    assert src[9].true_cam_lag_s is None
    assert src.lagged(9, 0.0, "camera").true_cam_lag_s is None  # lag 0 is the keyframe itself
    assert src.lagged(9, 0.3, "lidar").true_cam_lag_s is None
    np.testing.assert_array_equal(src.lagged(9, 0.3, "camera").true_cam_lag_s, np.full(6, 0.3))


def test_lagged_images_show_static_objects_where_the_corrected_camera_puts_them():
    """Back-project the lagged render's static-object pixels (depth and instance buffers) with
    ``camera_lag_correction(...) @ cam2lidar``: they land inside the objects' keyframe boxes.
    With the told ``cam2lidar`` many do not (the ego moved)."""
    src = SyntheticSource(_cfg(image_height=64, image_width=176), "train")
    i, lag = 33, 0.5
    s = src.lagged(i, lag, "camera")
    cams = src.render_frame(i, lag, lidar=False).cameras
    scene = src.scene_of(i)
    static = {int(k) for k, v in zip(scene.instance_ids, scene.motion[:, 3]) if v == 0}
    box_of = {int(k): j for j, k in enumerate(s.instance_ids) if int(k) in static}
    H, W = s.image_size
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    inside = {"corrected": [], "told": []}
    for c in range(6):
        seen = np.isin(cams.instance[c], list(box_of))
        if not seen.any():
            continue
        pix = np.stack([u[seen], v[seen], np.ones(seen.sum())], 1)
        in_cam = (pix @ np.linalg.inv(s.intrinsics[c]).T) * cams.depth[c][seen][:, None]  # z-depth
        boxes = s.boxes[[box_of[int(k)] for k in cams.instance[c][seen]]]
        for name, T in (
            ("corrected", camera_lag_correction(s, c, lag) @ s.cam2lidar[c]),
            ("told", s.cam2lidar[c]),
        ):
            p = in_cam @ T[:3, :3].T + T[:3, 3]
            inside[name].append(
                [points_in_boxes(p[k : k + 1], boxes[k : k + 1], 0.1)[0, 0] for k in range(len(p))]
            )
    corrected, told = np.concatenate(inside["corrected"]), np.concatenate(inside["told"])
    assert len(corrected) > 500
    assert corrected.all()
    assert told.mean() < 0.8, told.mean()


def test_ego_fields_are_computed_after_the_cache(tmp_path):
    cfg = _cfg(num_train=10, cache_dir=str(tmp_path))
    a = SyntheticSource(cfg, "train")
    key, lag = a[9], a.lagged(9, 0.2, "camera")
    for f in sorted(tmp_path.glob("*.npz")):
        with np.load(f) as z:
            assert not {"ego_times", "ego_poses", "true_cam_lag_s", "counterparts"} & set(z.files), f.name
    b = SyntheticSource(cfg, "train")  # reads the cache
    uncached = SyntheticSource(_cfg(num_train=10), "train")
    for name in ("ego_times", "ego_poses"):
        np.testing.assert_array_equal(getattr(b[9], name), getattr(key, name))
        np.testing.assert_array_equal(getattr(b.lagged(9, 0.2, "camera"), name), getattr(uncached[9], name))
    np.testing.assert_array_equal(b.lagged(9, 0.2, "camera").true_cam_lag_s, lag.true_cam_lag_s)


# ----------------------------------------------------------------------------- nuScenes mini2
def _matrix(record) -> np.ndarray:
    """(4, 4) of an ego_pose / calibrated_sensor record, by SciPy (quaternion w, x, y, z)."""
    w, x, y, z = record["rotation"]
    R = Rotation.from_quat([x, y, z, w]).as_matrix()  # SciPy's order is scalar-last
    return _rigid(R, record["translation"])


@pytest.fixture(scope="module")
def mini2(nusc_mini2):
    tables = {
        name: json.loads((nusc_mini2 / "v1.0-mini" / f"{name}.json").read_text())
        for name in ("ego_pose", "sample_data", "calibrated_sensor", "sensor")
    }
    return NuScenesSource(nusc_mini2, "v1.0-mini"), tables


def _keyframe_sd(tables, sample_token):
    cs = {r["token"]: r for r in tables["calibrated_sensor"]}
    sensor = {r["token"]: r["channel"] for r in tables["sensor"]}
    return {
        sensor[cs[sd["calibrated_sensor_token"]]["sensor_token"]]: sd
        for sd in tables["sample_data"]
        if sd["sample_token"] == sample_token and sd["is_key_frame"]
    }, cs


def test_mini2_carries_the_ego_pose_table(mini2):
    src, tables = mini2
    pose = {r["token"]: r for r in tables["ego_pose"]}
    for i in range(len(src)):
        s = src[i]
        by_channel, cs = _keyframe_sd(tables, s.token)
        assert len(by_channel) == 7  # no sweeps, no prev: the LiDAR pose plus the 6 cameras'
        expected = {sd["timestamp"]: _matrix(pose[sd["ego_pose_token"]]) for sd in by_channel.values()}
        np.testing.assert_array_equal(s.ego_times, sorted(expected))
        for t, P in zip(s.ego_times, s.ego_poses):
            np.testing.assert_allclose(P, expected[int(t)], atol=1e-9)
        lidar = by_channel["LIDAR_TOP"]
        assert s.timestamp == lidar["timestamp"]
        l2e = _matrix(cs[lidar["calibrated_sensor_token"]])
        for c, cam in enumerate(CAMERAS):
            np.testing.assert_allclose(camera_lag_correction(s, c, 0.0), np.eye(4), atol=1e-12)
            # The camera's ego pose relative to the LiDAR's, as the table says, in the LiDAR frame.
            E_l = _matrix(pose[lidar["ego_pose_token"]])
            E_c = _matrix(pose[by_channel[cam]["ego_pose_token"]])
            table_motion = _inv(E_l @ l2e) @ E_c @ l2e
            M_c = lidar_motion(s, s.cam_timestamps[c])
            np.testing.assert_allclose(M_c[:3, :3], table_motion[:3, :3], atol=1e-9)
            np.testing.assert_allclose(M_c[:3, 3], table_motion[:3, 3], atol=1e-6)
            # ... which is what puts the camera at its own timestamp: cam2lidar = M(t_c) inv(l2e) cam2ego.
            cam2ego = _matrix(cs[by_channel[cam]["calibrated_sensor_token"]])
            np.testing.assert_allclose(s.cam2lidar[c], M_c @ _inv(l2e) @ cam2ego, atol=1e-6)
            # Between two cameras: the relative ego motion of the table.
            other = CAMERAS[(c + 1) % 6]
            E_o = _matrix(pose[by_channel[other]["ego_pose_token"]])
            M_o = lidar_motion(s, s.cam_timestamps[(c + 1) % 6])
            np.testing.assert_allclose(l2e @ _inv(M_c) @ M_o @ _inv(l2e), _inv(E_c) @ E_o, atol=1e-6)


def test_mini2_lag_zero_records_zero_lag(mini2):
    src, _ = mini2
    np.testing.assert_array_equal(src.true_camera_lag_s(0, 0.0), np.zeros(6))
    s = src.lagged(0, 0.0, "camera")
    np.testing.assert_array_equal(s.true_cam_lag_s, np.zeros(6))
    assert src[0].true_cam_lag_s is None and src.lagged(0, 0.0, "lidar").true_cam_lag_s is None


# ----------------------------------------------------------------------------- nuScenes sweeps
def _builder():
    spec = importlib.util.spec_from_file_location("synthetic_nuscenes", HERE / "synthetic_nuscenes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SYN = _builder()


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_nuscenes_ego")
    info = SYN.build(root)
    return root, info


def _pose_matrix(p) -> np.ndarray:
    """(4, 4) of a builder ``Pose``, by applying it to the origin and the basis vectors."""
    R = np.stack([p.apply(e)[0] - p.t for e in np.eye(3)], 1)
    return _rigid(R, p.t)


def _builder_pose(scene_index: int, ts_us: int) -> np.ndarray:
    """(4, 4) the builder's closed-form ego pose at an absolute time."""
    scene = SYN.SCENES[scene_index]
    return _pose_matrix(SYN.ego_pose(scene, (ts_us - SYN.T0_US) / 1e6 - scene["t0_s"]))


@pytest.mark.parametrize("max_lag_s", [1.0, 0.3])
def test_sweeps_carry_the_lidar_prev_chain_and_the_cameras(sweeps, max_lag_s):
    root, info = sweeps
    src = NuScenesSource(root, SYN.VERSION, max_lag_s=max_lag_s)
    s = src[2]  # synth-0001 keyframe at 1.0 s: 20 Hz sweeps back to 0 s
    chains = info["chains"]["synth-0001"]
    lidar = [f["ts"] for f in chains["LIDAR_TOP"] if s.timestamp - max_lag_s * 1e6 <= f["ts"] <= s.timestamp]
    assert len(lidar) == round(max_lag_s * 20) + 1
    np.testing.assert_array_equal(s.ego_times, sorted(set(lidar) | set(s.cam_timestamps.tolist())))
    for t, P in zip(s.ego_times, s.ego_poses):
        np.testing.assert_allclose(P, _builder_pose(0, int(t)), atol=1e-9)


def test_sweeps_true_cam_lag_and_the_corrected_camera(sweeps):
    root, info = sweeps
    src = NuScenesSource(root, SYN.VERSION)
    lag = 0.3
    s, key = src.lagged(2, lag, "camera"), src[2]
    chosen = src.lagged_sample_data(2, lag, "camera")
    chains = info["chains"]["synth-0001"]
    ts_of = {f["token"]: f["ts"] for ch in CAMERAS for f in chains[ch]}
    expected = (key.cam_timestamps - np.array([ts_of[chosen[c]] for c in CAMERAS])) / 1e6
    np.testing.assert_array_equal(s.true_cam_lag_s, expected)
    np.testing.assert_array_equal(src.true_camera_lag_s(2, lag), expected)
    assert np.all(np.abs(expected - lag) < 0.5 / 12 + 1e-6)  # the nearest 12 Hz frame
    # The ego poses are the keyframe's: the lagged frames' times are not among them.
    np.testing.assert_array_equal(s.ego_times, key.ego_times)
    assert not set(ts_of[chosen[c]] for c in CAMERAS) & set(s.ego_times.tolist())
    # Corrected by the true lag, the told camera is where the builder's ego put it then
    # (20 Hz LiDAR poses interpolated; the ego accelerates at 1 m/s^2: ~0.3 mm chord error).
    l2g = _builder_pose(0, s.timestamp) @ _pose_matrix(SYN.LIDAR_CALIB)
    for c in range(6):
        truth = _inv(l2g) @ _builder_pose(0, ts_of[chosen[CAMERAS[c]]]) @ _pose_matrix(SYN.camera_calib(c)[0])
        got = camera_lag_correction(s, c, expected[c]) @ s.cam2lidar[c]
        assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 1e-3
        assert _angle(got[:3, :3], truth[:3, :3]) < 1e-6


# ----------------------------------------------------------------------------- interpolation
def _random_rigid(rng) -> np.ndarray:
    return _rigid(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-50, 50, 3))


def _knot_times(rng, n) -> np.ndarray:
    return np.cumsum(rng.integers(10_000, 200_000, n)) + 1_600_000_000_000_000


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6))
def test_interpolation_returns_the_knots(seed, n):
    rng = np.random.default_rng(seed)
    times = _knot_times(rng, n)
    P = np.stack([_random_rigid(rng) for _ in range(n)])
    np.testing.assert_allclose(interpolate_poses(times, P, times), P, atol=1e-9)
    # The torch twin, on relative times in float64.
    dt = torch.from_numpy((times - times[0]) / 1e6)[None]
    got = interpolate_motion(torch.from_numpy(P)[None], dt, dt)
    np.testing.assert_allclose(got[0].numpy(), P, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 6))
def test_interpolation_is_exact_on_constant_velocity_and_rotation_rate_tracks(seed, n):
    """p(t) = p0 + v t and R(t) = exp(t ω) R0 (SciPy), sampled at knots: the interpolation, and
    the extrapolation up to 1 s beyond them, give the track itself."""
    rng = np.random.default_rng(seed)
    times = _knot_times(rng, n)
    p0, v, omega = rng.uniform(-50, 50, 3), rng.uniform(-15, 15, 3), rng.uniform(-1.5, 1.5, 3)
    R0 = Rotation.random(random_state=rng)

    def track(t_us):
        t = (np.asarray(t_us, dtype=np.float64) - times[0]) / 1e6
        R = (Rotation.from_rotvec(t[:, None] * omega) * R0).as_matrix()
        return np.stack([_rigid(r, p0 + v * x) for r, x in zip(R, t)])

    queries = rng.uniform(times[0] - 1e6, times[-1] + 1e6, 25)
    np.testing.assert_allclose(interpolate_poses(times, track(times), queries), track(queries), atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sizes=st.lists(st.integers(1, 5), min_size=1, max_size=3))
def test_numpy_and_torch_agree_with_padding_and_extrapolation(seed, sizes):
    rng = np.random.default_rng(seed)
    B, T = len(sizes), max(sizes)
    motion = np.tile(np.eye(4), (B, T, 1, 1))
    dt = np.full((B, T), np.nan)
    knots = []
    for b, n in enumerate(sizes):
        times = np.sort(rng.choice(np.arange(-1_000_000, 100_000, 10_000), n, replace=False))
        P = np.stack(
            [_rigid(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-10, 10, 3)) for _ in range(n)]
        )
        motion[b, :n], dt[b, :n] = P, times / 1e6
        knots.append((times, P))
    q = rng.uniform(-1.5, 0.5, (B, 3, 4))  # inside and outside every track
    got = interpolate_motion(torch.from_numpy(motion), torch.from_numpy(dt), torch.from_numpy(q)).numpy()
    assert got.shape == (B, 3, 4, 4, 4)
    for b, (times, P) in enumerate(knots):
        np.testing.assert_allclose(got[b], interpolate_poses(times, P, q[b] * 1e6), atol=1e-9)


def test_interpolate_motion_is_differentiable_in_time():
    P0, P1 = np.eye(4), _rigid(Rotation.from_rotvec([0.0, 0.0, 0.1]).as_matrix(), [1.0, 2.0, 0.0])
    motion = torch.from_numpy(np.stack([P0, P1]))[None]
    dt = torch.tensor([[-0.1, 0.0]], dtype=torch.float64)
    t = torch.tensor([[-0.04, -0.2]], dtype=torch.float64, requires_grad=True)
    out = interpolate_motion(motion, dt, t)
    out[..., :3, 3].sum().backward()
    # d(translation)/dt is the knots' velocity (1, 2, 0) / 0.1 s, also when extrapolating.
    np.testing.assert_allclose(t.grad.numpy(), [[30.0, 30.0]], atol=1e-9)


# ----------------------------------------------------------------------------- collate
def _with_track(s, n, seed=0):
    rng = np.random.default_rng(seed)
    times = s.timestamp - 50_000 * np.arange(n - 1, -1, -1)
    yaw = np.linspace(-0.05, 0.0, n)
    poses = np.stack(
        [
            _rigid(Rotation.from_euler("z", y).as_matrix(), [10.0 * k / n, rng.normal(), 0.0])
            for k, y in enumerate(yaw)
        ]
    )
    poses[-1] = s.ego2global  # the keyframe pose is the LiDAR timestamp's
    return s.replace(ego_times=times, ego_poses=poses)


def test_collate_carries_relative_motion_with_padding():
    a = _with_track(make_sample(seed=0, n_points=50), 5)
    b = make_sample(seed=1, n_points=50)  # no trajectory
    c = _with_track(make_sample(seed=2, n_points=50), 3).replace(
        cam_timestamps=np.arange(6) * 10_000 + 990_000, true_cam_lag_s=np.full(6, 0.25)
    )
    batch = collate([a, b, c])
    assert batch.lidar_motion.shape == (3, 5, 4, 4) and batch.lidar_motion.dtype == torch.float32
    assert batch.motion_dt.shape == (3, 5) and batch.motion_dt.dtype == torch.float32
    np.testing.assert_allclose(batch.motion_dt[0].numpy(), [-0.2, -0.15, -0.1, -0.05, 0.0], atol=1e-7)
    # No trajectory: one row, identity at dt = 0; the rest NaN-padded and identity.
    assert batch.motion_dt[1, 0] == 0 and torch.isnan(batch.motion_dt[1, 1:]).all()
    assert torch.isnan(batch.motion_dt[2, 3:]).all() and not torch.isnan(batch.motion_dt[2, :3]).any()
    eye = torch.eye(4)
    assert torch.equal(batch.lidar_motion[1], eye.expand(5, 4, 4))
    assert torch.equal(batch.lidar_motion[2, 3:], eye.expand(2, 4, 4))
    for i, s in enumerate((a, c)):
        n = len(s.ego_times)
        ref = lidar_motion(s, s.ego_times)
        np.testing.assert_allclose(batch.lidar_motion[2 * i, :n].numpy(), ref, atol=1e-6)
    np.testing.assert_allclose(
        batch.cam_dt.numpy(), np.stack([np.zeros(6), np.zeros(6), (np.arange(6) - 1) / 100]), atol=1e-7
    )
    np.testing.assert_array_equal(
        batch.true_cam_lag.numpy(), np.stack([np.zeros(6), np.zeros(6), np.full(6, 0.25)])
    )
    np.testing.assert_allclose(
        batch.true_cam2lidar.numpy(), np.stack([s.cam2lidar for s in (a, b, c)]), atol=1e-6
    )
    # Batch.to keeps the new fields; a hand-built Batch needs none of them.
    moved = batch.to("cpu")
    assert torch.equal(moved.lidar_motion, batch.lidar_motion) and torch.equal(
        moved.true_cam_lag, batch.true_cam_lag
    )
    required = [
        f.name for f in dataclasses.fields(Batch) if f.default is f.default_factory is dataclasses.MISSING
    ]
    bare = Batch(**{k: getattr(batch, k) for k in required})
    assert bare.lidar_motion is None and bare.to("cpu").true_cam2lidar is None


def test_collate_true_cam2lidar_is_the_captured_calibration():
    s = make_sample(seed=4, n_points=20)
    told = s.cam2lidar.copy()
    told[:, :3, 3] += 0.5
    batch = collate([s.replace(cam2lidar=told, true_cam2lidar=s.cam2lidar)])
    np.testing.assert_allclose(batch.true_cam2lidar[0].numpy(), s.cam2lidar, atol=1e-6)
    np.testing.assert_allclose(batch.cam2lidar[0].numpy(), told, atol=1e-6)


def test_torch_lag_correction_matches_numpy_on_a_lagged_synthetic_camera(src):
    s = src.lagged(33, 0.3, "camera")
    batch = collate([s, src[17]])
    lag = batch.true_cam_lag
    got = motion_lag_correction(batch.lidar_motion, batch.motion_dt, batch.cam_dt, lag)
    assert got.shape == (2, 6, 4, 4)
    for c in range(6):
        np.testing.assert_allclose(got[0, c].numpy(), camera_lag_correction(s, c, 0.3), atol=2e-5)
    np.testing.assert_allclose(got[1].numpy(), np.tile(np.eye(4), (6, 1, 1)), atol=1e-6)  # no lag


def test_array_functions_match_the_sample_functions(src):
    s = src.lagged(9, 0.2, "camera")
    t = s.timestamp - np.array([[0.11e6, 0.5e6]])
    np.testing.assert_array_equal(
        lidar_motion_arrays(s.ego_times, s.ego_poses, s.lidar2ego, s.ego2global, t), lidar_motion(s, t)
    )
    np.testing.assert_array_equal(
        lag_correction_arrays(s.ego_times, s.ego_poses, s.lidar2ego, s.ego2global, s.cam_timestamps[2], 0.2),
        camera_lag_correction(s, 2, 0.2),
    )
    bare = s.replace(ego_times=None, ego_poses=None)
    np.testing.assert_array_equal(lidar_motion(bare, t), np.tile(np.eye(4), (1, 2, 1, 1)))
    one = s.replace(ego_times=s.ego_times[-1:], ego_poses=s.ego_poses[-1:])
    np.testing.assert_allclose(camera_lag_correction(one, 0, 0.5), np.eye(4), atol=1e-12)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "changes,needle",
    [
        (dict(ego_times=np.array([1, 2])), "'ego_poses' is None but 'ego_times' is set"),
        (dict(ego_poses=np.tile(np.eye(4), (2, 1, 1))), "'ego_times' is None but 'ego_poses' is set"),
        (
            dict(ego_times=np.array([2, 1]), ego_poses=np.tile(np.eye(4), (2, 1, 1))),
            "'ego_times' must be strictly increasing",
        ),
        (
            dict(ego_times=np.array([1, 1]), ego_poses=np.tile(np.eye(4), (2, 1, 1))),
            "'ego_times' must be strictly increasing",
        ),
        (
            dict(ego_times=np.array([1.5, 2.0]), ego_poses=np.tile(np.eye(4), (2, 1, 1))),
            "'ego_times' must be whole microseconds",
        ),
        (
            dict(ego_times=np.array([1, 2, 3]), ego_poses=np.tile(np.eye(4), (2, 1, 1))),
            "'ego_poses' has shape (2, 4, 4)",
        ),
        (dict(ego_times=np.array([1]), ego_poses=2 * np.eye(4)[None]), "'ego_poses' must be rigid"),
        (dict(ego_times=np.array([1]), ego_poses=np.full((1, 4, 4), np.nan)), "'ego_poses' has non-finite"),
        (dict(true_cam_lag_s=np.zeros(5)), "'true_cam_lag_s' has shape (5,)"),
        (dict(true_cam_lag_s=np.full(6, np.inf)), "'true_cam_lag_s' has non-finite"),
    ],
)
def test_invalid_ego_fields_are_named(changes, needle):
    s = make_sample(n_points=10)
    with pytest.raises(SampleError) as e:
        s.replace(**changes)
    assert needle in str(e.value) and "test-0" in str(e.value)
