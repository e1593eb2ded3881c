"""The synthetic rig is nuScenes scene-0061's, and its derived calibration is right."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from contrastalign.classes import CAMERAS
from contrastalign.data.synthetic.rig import DEFAULT_RIG_PATH, load_rig

REPO = Path(__file__).resolve().parents[2]


def _load_tool():
    spec = importlib.util.spec_from_file_location("extract_rig", REPO / "tools" / "extract_rig.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pose(entry: dict) -> np.ndarray:
    w, x, y, z = entry["rotation"]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy is scalar-last
    T[:3, 3] = entry["translation"]
    return T


def test_packaged_rig_equals_a_fresh_extraction(nusc_mini2):
    fresh = _load_tool().extract_rig(nusc_mini2)
    packaged = json.loads(DEFAULT_RIG_PATH.read_text())
    assert fresh["sensors"] == packaged["sensors"]
    assert [s["channel"] for s in packaged["sensors"]] == ["LIDAR_TOP", *CAMERAS]


def test_rig_matches_the_raw_calibrated_sensor_table(nusc_mini2):
    tables = nusc_mini2 / "v1.0-mini"
    sensors = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    sample = "ca9a282c9e77460f8360f564131a8af5"  # scene-0061's keyframe (see the data README)
    used = {
        sd["calibrated_sensor_token"]
        for sd in json.loads((tables / "sample_data.json").read_text())
        if sd["sample_token"] == sample
    }
    calib = {
        sensors[c["sensor_token"]]: c
        for c in json.loads((tables / "calibrated_sensor.json").read_text())
        if c["token"] in used
    }
    rig = load_rig()
    lidar2ego = _pose(calib["LIDAR_TOP"])
    np.testing.assert_allclose(rig.lidar2ego, lidar2ego, atol=1e-12)
    for i, cam in enumerate(CAMERAS):
        cam2ego = _pose(calib[cam])
        np.testing.assert_allclose(rig.cam2ego[i], cam2ego, atol=1e-12)
        np.testing.assert_allclose(rig.cam2lidar[i], np.linalg.inv(lidar2ego) @ cam2ego, atol=1e-12)
        np.testing.assert_allclose(rig.native_intrinsics[i], calib[cam]["camera_intrinsic"], atol=0)


def test_sensor_frames_point_the_expected_way():
    rig = load_rig()
    # LIDAR_TOP: x to the right, y forward (ego x), about 1.84 m up.
    np.testing.assert_allclose(rig.lidar2ego[:3, 1], [1, 0, 0], atol=0.03)
    assert 1.7 < rig.lidar2ego[2, 3] < 2.0
    optical_axis = {cam: rig.cam2ego[i][:3, 2] for i, cam in enumerate(CAMERAS)}
    np.testing.assert_allclose(optical_axis["CAM_FRONT"], [1, 0, 0], atol=0.03)
    np.testing.assert_allclose(optical_axis["CAM_BACK"], [-1, 0, 0], atol=0.03)
    assert optical_axis["CAM_FRONT_LEFT"][1] > 0.5 and optical_axis["CAM_FRONT_RIGHT"][1] < -0.5
    for i in range(6):  # image y (down) points down in the ego frame
        assert rig.cam2ego[i][2, 1] < -0.99


def test_intrinsics_are_scaled_not_cropped():
    rig = load_rig()
    K = rig.intrinsics(128, 352)
    front = rig.native_intrinsics[0]
    assert K[0, 0, 0] == pytest.approx(front[0, 0] * 352 / 1600)
    assert K[0, 0, 2] == pytest.approx(front[0, 2] * 352 / 1600)
    assert K[0, 1, 1] == pytest.approx(front[1, 1] * 128 / 900)
    assert K[0, 1, 2] == pytest.approx(front[1, 2] * 128 / 900)
    assert np.all(K[:, 2] == [0, 0, 1])
    with pytest.raises(ValueError, match="positive"):
        rig.intrinsics(0, 352)


def test_missing_rig_file_says_how_to_regenerate(tmp_path):
    with pytest.raises(FileNotFoundError, match="extract_rig"):
        load_rig(tmp_path / "nope.json")
