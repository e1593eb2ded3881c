"""The nuScenes reader on a tiny synthetic dataset with sweep chains and prev/next annotations
(``devkit_reference/synthetic_nuscenes.py``): velocities, sweep accumulation and temporal lag,
which ``nuscenes-mini2`` cannot exercise. References: nuscenes-devkit 1.2.0 values stored in
``devkit_reference/synthetic_reference.json``, the builder's own geometry, and brute force."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from PIL import Image

from contrastalign.classes import ATTRIBUTE_TO_ID, CAMERAS, CLASS_TO_ID
from contrastalign.config.compose import compose_config
from contrastalign.data.nuscenes import NuScenesSource, official_split_scenes
from contrastalign.data.source import TemporalLagUnavailable
from contrastalign.geometry.boxes import lidar_to_nusc, points_in_boxes

HERE = Path(__file__).parent / "devkit_reference"
REF = json.loads((HERE / "synthetic_reference.json").read_text())
CAM_HALF = 0.5 / 12 + 1e-6  # half a camera period (12 Hz), s


def _builder():
    spec = importlib.util.spec_from_file_location("synthetic_nuscenes", HERE / "synthetic_nuscenes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SYN = _builder()


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_nuscenes")
    info = SYN.build(root)
    info["root"] = root
    return info


@pytest.fixture(scope="module")
def src(synth) -> NuScenesSource:
    return NuScenesSource(synth["root"], SYN.VERSION)


def _chain_frames(synth, scene: str, channel: str) -> list[dict]:
    return synth["chains"][scene][channel]


def _brute_force_lag(frames: list[dict], key_token: str, lag_s: float) -> tuple[str, float]:
    """(token, |dt| in s) of the frame at or before the keyframe closest to key_ts - lag_s;
    ties to the more recent frame."""
    key = next(f for f in frames if f["token"] == key_token)
    target = key["ts"] - lag_s * 1e6
    earlier = [f for f in frames if f["ts"] <= key["ts"]]
    best = min(earlier, key=lambda f: (abs(f["ts"] - target), -f["ts"]))
    return best["token"], abs(best["ts"] - target) / 1e6


def _keyframe_token(synth, scene: str, k: int, channel: str) -> str:
    kfs = [f for f in _chain_frames(synth, scene, channel) if f["kf"]]
    return kfs[k]["token"]


# ----------------------------------------------------------------- structure and devkit parity
def test_reference_was_made_from_this_builder(synth):
    assert synth["tables_sha256"] == REF["tables_sha256"], (
        "the synthetic builder changed: rerun tools/devkit_reference/make_projection_reference.py in the devkit venv"
    )


def test_order_scenes_night_and_timestamps(src, synth):
    assert src.sample_tokens == synth["keyframes"]["synth-0001"] + synth["keyframes"]["synth-0002"]
    assert [r["token"] for r in REF["samples"]] == src.sample_tokens
    s0, s4 = src[0], src[4]
    assert (s0.scene, s0.night) == ("synth-0001", False)
    assert (s4.scene, s4.night) == ("synth-0002", True)  # "Night, rain"
    lidar_kf = [f for f in _chain_frames(synth, "synth-0001", "LIDAR_TOP") if f["kf"]]
    assert src[1].timestamp == lidar_kf[1]["ts"]
    for c, cam in enumerate(CAMERAS):
        cam_kf = [f for f in _chain_frames(synth, "synth-0001", cam) if f["kf"]]
        assert src[1].cam_timestamps[c] == cam_kf[1]["ts"]
    assert s0.images.shape == (6, SYN.IMG_H, SYN.IMG_W, 3)


@pytest.mark.parametrize("index", range(5))
def test_matches_devkit(src, index):
    ref = REF["samples"][index]["annotations"]
    s = src[index]
    anns = src.annotations(index)
    assert {a.token for a in anns} == set(ref)
    ours_pts = points_in_boxes(s.points, np.stack([a.box for a in anns])).sum(1)
    for a, n in zip(anns, ours_pts):
        r = ref[a.token]
        assert a.category == r["category"]
        np.testing.assert_allclose(a.box[:3], r["center_lidar"], atol=1e-9)
        np.testing.assert_allclose(a.box[[4, 3, 5]], r["wlh"], atol=1e-12)
        assert abs((a.box[6] - r["yaw_lidar"] + np.pi) % (2 * np.pi) - np.pi) < 1e-9
        v_ref = np.array([np.nan if v is None else v for v in r["velocity_global"]])
        np.testing.assert_allclose(a.velocity_global, v_ref, atol=1e-9, equal_nan=True)
        assert n == r["points_in_box"] == a.num_lidar_pts
        for c, cam in enumerate(CAMERAS):
            lidar2cam = np.linalg.inv(s.cam2lidar[c])
            p = lidar2cam[:3, :3] @ a.box[:3] + lidar2cam[:3, 3]
            if cam in r["pixels"]:
                uvw = s.intrinsics[c] @ p
                np.testing.assert_allclose(uvw[:2] / uvw[2], r["pixels"][cam], atol=1e-6)
            else:
                assert p[2] <= 0


def test_velocity_rule_by_hand(src):
    """car: x(t) = 12 + 6t + 0.6t^2, y(t) = 6 + 1.5t - 0.4t^2 (offsets from the origin), keyframes
    at 0, 0.5, 1, 3 s. Devkit rule: centred difference when prev and next exist (up to 3 s),
    one-sided otherwise (up to 1.5 s), else NaN."""

    def pos(t):
        return np.array([12 + 6 * t + 0.6 * t * t, 6 + 1.5 * t - 0.4 * t * t, 0.0])

    expected = [
        (pos(0.5) - pos(0.0)) / 0.5,  # next only
        (pos(1.0) - pos(0.0)) / 1.0,  # centred
        (pos(3.0) - pos(0.5)) / 2.5,  # centred, 2.5 s <= 2 x 1.5 s
        np.full(3, np.nan),  # prev only, 2 s > 1.5 s
    ]
    for k in range(4):
        car = next(a for a in src.annotations(k) if a.category == "vehicle.car")
        np.testing.assert_allclose(car.velocity_global, expected[k], atol=1e-9, equal_nan=True)
    truck = next(a for a in src.annotations(4) if a.category == "vehicle.truck")
    assert np.isnan(truck.velocity_global).all()  # a single annotation


def test_lidar_frame_velocity_is_the_devkit_global_xy_rotated(src):
    """mmdet3d's convention: the global (vx, vy, 0) rotated into the LiDAR frame, z dropped.
    Rotated here with the builder's own quaternions."""
    for index in range(5):
        s = src[index]
        scene = SYN.SCENES[0 if index < 4 else 1]
        ego = SYN.ego_pose(scene, scene["keyframes_s"][index if index < 4 else 0])
        ref = REF["samples"][index]["annotations"]
        det = [a for a in src.annotations(index) if a.detection_class is not None]
        for a, box in zip(det, s.boxes):
            v = np.array([np.nan if x is None else x for x in ref[a.token]["velocity_global"]])
            v[2] = 0.0
            conj = np.array([1, -1, -1, -1])
            v_lidar = SYN.q_rotate(SYN.LIDAR_CALIB.q * conj, SYN.q_rotate(ego.q * conj, v))[0]
            np.testing.assert_allclose(box[7:9], v_lidar[:2], atol=1e-9, equal_nan=True)
        # Back to global: exact up to the LiDAR's tilt (the z component is dropped).
        g = lidar_to_nusc(s.boxes, s.lidar2global)["velocity"]
        v_ref = np.array(
            [[np.nan if x is None else x for x in ref[a.token]["velocity_global"][:2]] for a in det]
        )
        np.testing.assert_allclose(g, v_ref, atol=1e-3, equal_nan=True)


def test_labels_attributes_instances(src, synth):
    instances = [r["token"] for r in json.loads((synth["root"] / SYN.VERSION / "instance.json").read_text())]
    s = src[0]
    # debris is not a detection class: 5 annotations, 4 boxes.
    assert len(src.annotations(0)) == 5 and len(s.boxes) == 4
    names = [a.category for a in src.annotations(0) if a.detection_class is not None]
    assert names == [
        "vehicle.car",
        "human.pedestrian.adult",
        "movable_object.barrier",
        "movable_object.trafficcone",
    ]
    assert s.labels.tolist() == [CLASS_TO_ID[c] for c in ("car", "pedestrian", "barrier", "traffic_cone")]
    assert s.attributes.tolist() == [
        ATTRIBUTE_TO_ID["vehicle.moving"],
        ATTRIBUTE_TO_ID["pedestrian.moving"],
        -1,
        -1,
    ]
    assert s.num_lidar_pts.tolist() == [9, 5, 4, 0] and s.num_radar_pts.tolist() == [3, 0, 1, 0]
    det = [a for a in src.annotations(0) if a.detection_class is not None]
    assert s.instance_ids.tolist() == [instances.index(a.instance_token) for a in det]
    # The car keeps its id across keyframes.
    assert src[3].instance_ids[0] == s.instance_ids[0]


# ----------------------------------------------------------------- sweeps
def _to_global(sample, pts):
    T = sample.lidar2global
    return pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]


def _nearest(a, b):
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(1)


def test_sweeps_are_motion_compensated_onto_the_static_world(synth):
    src = NuScenesSource(synth["root"], SYN.VERSION, num_sweeps=3)
    key = NuScenesSource(synth["root"], SYN.VERSION)[1]
    s = src[1]
    lattice = synth["lattice_global"]["synth-0001"]
    n_sweep = len(lattice)  # each sweep: the lattice + 3 ego returns, which are dropped
    assert len(s.points) == len(key.points) + 3 * n_sweep
    np.testing.assert_array_equal(s.points[: len(key.points)], key.points)
    extra = s.points[len(key.points) :]
    # Intensity holds the frame index: the 3 sweeps before keyframe 1 (frame 10) are 9, 8, 7.
    assert [int(extra[i * n_sweep, 3]) for i in range(3)] == [9, 8, 7]
    assert _nearest(_to_global(s, extra), lattice).max() < 1e-3
    # Without compensation (points left in each sweep's frame) they would miss by ~0.4 m per sweep.
    raw = np.concatenate(
        [
            np.fromfile(synth["root"] / f["file"], dtype=np.float32).reshape(-1, 5)
            for f in _sweeps_before(synth, 1, 3)
        ]
    )
    raw = raw[~((np.abs(raw[:, 0]) < 1) & (np.abs(raw[:, 1]) < 1))]
    assert _nearest(_to_global(s, raw), lattice).max() > 0.3


def _sweeps_before(synth, k: int, n: int) -> list[dict]:
    frames = _chain_frames(synth, "synth-0001", "LIDAR_TOP")
    i = [j for j, f in enumerate(frames) if f["kf"]][k]
    return frames[i - n : i][::-1]


def test_fewer_sweeps_than_asked_warns(synth):
    src = NuScenesSource(synth["root"], SYN.VERSION, num_sweeps=3)
    with pytest.warns(UserWarning, match="only 0 previous sweeps"):
        s = src[0]  # the first frame of the scene
    assert len(s.points) == len(NuScenesSource(synth["root"], SYN.VERSION)[0].points)


# ----------------------------------------------------------------- temporal lag
@settings(max_examples=60, deadline=None)
@given(
    index=st.integers(0, 4),
    lag_s=st.floats(0.0, 1.2, allow_nan=False),
    modality=st.sampled_from(["camera", "lidar"]),
)
@example(index=1, lag_s=0.1, modality="camera")  # available
@example(index=2, lag_s=0.3, modality="lidar")  # available, a sweep
@example(index=0, lag_s=0.1, modality="camera")  # scene start: unavailable
@example(index=3, lag_s=1.5, modality="lidar")  # gap in keyframes, sweeps continue
def test_lagged_sample_data_is_the_closest_earlier_frame(src, synth, index, lag_s, modality):
    scene = "synth-0001" if index < 4 else "synth-0002"
    k = index if index < 4 else 0
    channels = ("LIDAR_TOP",) if modality == "lidar" else CAMERAS
    expected, too_far = {}, False
    for ch in channels:
        frames = _chain_frames(synth, scene, ch)
        tok, dt = _brute_force_lag(frames, _keyframe_token(synth, scene, k, ch), lag_s)
        expected[ch] = tok
        too_far |= dt > src.lag_tolerance_s
    if too_far:
        with pytest.raises(TemporalLagUnavailable):
            src.lagged_sample_data(index, lag_s, modality)
    else:
        assert src.lagged_sample_data(index, lag_s, modality) == expected


def test_lagged_camera_replaces_only_the_images(src, synth):
    key = src[2]
    s = src.lagged(2, 0.3, "camera")
    chosen = src.lagged_sample_data(2, 0.3, "camera")
    for c, cam in enumerate(CAMERAS):
        frames = _chain_frames(synth, "synth-0001", cam)
        f = next(f for f in frames if f["token"] == chosen[cam])
        assert not f["kf"] and abs((key.cam_timestamps[c] - f["ts"]) / 1e6 - 0.3) < CAM_HALF
        np.testing.assert_array_equal(
            s.images[c], np.asarray(Image.open(synth["root"] / f["file"]).convert("RGB"))
        )
        assert not np.array_equal(s.images[c], key.images[c])
    for name in (
        "points",
        "boxes",
        "cam2lidar",
        "intrinsics",
        "cam_timestamps",
        "lidar2ego",
        "ego2global",
        "labels",
    ):
        np.testing.assert_array_equal(getattr(s, name), getattr(key, name))
    assert s.token == key.token and s.timestamp == key.timestamp


def test_lagged_lidar_stays_in_the_old_sensor_frame(src, synth):
    key = src[1]
    s = src.lagged(1, 0.2, "lidar")
    f = _sweeps_before(synth, 1, 4)[-1]  # 0.2 s = 4 sweeps at 20 Hz
    assert src.lagged_sample_data(1, 0.2, "lidar") == {"LIDAR_TOP": f["token"]}
    np.testing.assert_array_equal(
        s.points, np.fromfile(synth["root"] / f["file"], dtype=np.float32).reshape(-1, 5)
    )
    for name in ("images", "boxes", "cam2lidar", "lidar2ego", "ego2global"):
        np.testing.assert_array_equal(getattr(s, name), getattr(key, name))
    # Read with the keyframe's pose, the old static world is displaced (the corruption).
    lattice = synth["lattice_global"]["synth-0001"]
    # (the builder writes the lattice first, in order; the ego moved 1.6 m and turned 2.3 deg)
    shift = np.linalg.norm(_to_global(s, s.points[: len(lattice)]) - lattice, axis=1)
    assert shift.min() > 0.3 and np.median(shift) > 1.0


def test_lagged_lidar_with_sweeps_accumulates_into_the_old_frame(synth):
    src = NuScenesSource(synth["root"], SYN.VERSION, num_sweeps=2)
    s = src.lagged(2, 0.1, "lidar")  # keyframe 2 is frame 20; lag 0.1 s -> frame 18
    frames = _chain_frames(synth, "synth-0001", "LIDAR_TOP")
    old = np.fromfile(synth["root"] / frames[18]["file"], dtype=np.float32).reshape(-1, 5)
    n = len(synth["lattice_global"]["synth-0001"])
    assert len(s.points) == len(old) + 2 * n
    np.testing.assert_array_equal(s.points[: len(old)], old)
    # Sweeps 17 and 16 land on frame 18's own lattice points (same sensor frame).
    np.testing.assert_array_less(
        _nearest(s.points[len(old) :, :3].astype(float), old[:n, :3].astype(float)), 1e-3
    )


def test_lagged_unavailable_at_scene_start_and_without_camera_history(src):
    with pytest.raises(TemporalLagUnavailable, match="prev chain is empty"):
        src.lagged(0, 0.1, "camera")
    with pytest.raises(TemporalLagUnavailable, match="CAM_"):
        src.lagged(4, 0.1, "camera")  # synth-0002 has LiDAR sweeps but no earlier camera frames
    s = src.lagged(4, 0.1, "lidar")
    assert len(s.points) > 0
    # Beyond the history: the closest earlier frame is too far from the target.
    with pytest.raises(TemporalLagUnavailable, match="closest earlier frame is"):
        src.lagged(4, 1.0, "lidar")


def test_lagged_rejects_bad_arguments(src):
    with pytest.raises(ValueError, match="modality"):
        src.lagged(1, 0.1, "radar")
    with pytest.raises(ValueError, match="lag_s"):
        src.lagged(1, -0.1, "camera")
    with pytest.raises(IndexError, match="out of range"):
        src[5]


# ----------------------------------------------------------------- scenes and config
def test_scene_selection(synth):
    only = NuScenesSource(synth["root"], SYN.VERSION, scenes=["synth-0002"])
    assert len(only) == 1 and only[0].scene == "synth-0002"
    with pytest.raises(ValueError, match="synth-0009"):
        NuScenesSource(synth["root"], SYN.VERSION, scenes=["synth-0002", "synth-0009"])
    kept = NuScenesSource(
        synth["root"], SYN.VERSION, scenes=["synth-0002", "synth-0009"], missing_scenes="ignore"
    )
    assert len(kept) == 1
    with pytest.raises(ValueError, match="none of the 1 requested scenes"):
        NuScenesSource(synth["root"], SYN.VERSION, scenes=["scene-0001"], missing_scenes="ignore")


def test_from_config(synth):
    cfg = compose_config(
        [
            "data=nuscenes",
            f"data.root={synth['root']}",
            f"data.version={SYN.VERSION}",
            "data.train_scenes=[synth-0001]",
            "data.num_sweeps=2",
        ]
    )
    train = NuScenesSource.from_config(cfg.data, "train")
    assert (len(train), train.split, train.num_sweeps) == (4, "train", 2)
    val = NuScenesSource.from_config(cfg.data, "val")  # null and not v1.0-trainval: every scene
    assert len(val) == 5
    with pytest.raises(ValueError, match="split=test is an official split of v1.0-test"):
        NuScenesSource.from_config(cfg.data, "test")
    with pytest.raises(ValueError, match="split must be one of"):
        NuScenesSource.from_config(cfg.data, "testing")


def test_official_splits_are_the_devkit_lists():
    splits = official_split_scenes()
    # nuScenes: 850 annotated scenes = 700 train + 150 val; 150 test; mini 8 + 2.
    assert {k: len(v) for k, v in splits.items()} == {
        "train": 700,
        "val": 150,
        "test": 150,
        "mini_train": 8,
        "mini_val": 2,
    }
    assert not set(splits["train"]) & set(splits["val"])
    assert "scene-0061" in splits["train"] and "scene-0103" in splits["val"]
    assert set(splits["mini_train"] + splits["mini_val"]) <= set(splits["train"] + splits["val"])
