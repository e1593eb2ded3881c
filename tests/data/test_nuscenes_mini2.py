"""The nuScenes reader on the real frames of ``nuscenes-mini2``, against the tables read
directly, the folder's README, shapely, and values stored from nuscenes-devkit 1.2.0
(``tests/data/devkit_reference/mini2_reference.json``, written by
``tools/devkit_reference/make_projection_reference.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image

from contrastalign.classes import CAMERAS, CATEGORY_TO_CLASS, CLASS_TO_ID
from contrastalign.data.nuscenes import NuScenesSource
from contrastalign.data.source import SampleSource, TemporalLagUnavailable
from contrastalign.geometry.boxes import lidar_to_nusc, points_in_boxes
from contrastalign.geometry.transforms import make_transform, quat_to_matrix

REF = json.loads((Path(__file__).parent / "devkit_reference" / "mini2_reference.json").read_text())
TOKENS = ("ca9a282c9e77460f8360f564131a8af5", "fd8420396768425eabec9bdddf7e64b6")


@pytest.fixture(scope="module")
def src(nusc_mini2) -> NuScenesSource:
    return NuScenesSource(nusc_mini2, "v1.0-mini")


@pytest.fixture(scope="module")
def samples(src):
    return [src[i] for i in range(len(src))]


@pytest.fixture(scope="module")
def raw(nusc_mini2):
    """The tables, read here with json alone."""
    return {
        name: {r["token"]: r for r in json.loads((nusc_mini2 / "v1.0-mini" / f"{name}.json").read_text())}
        for name in (
            "sample_annotation",
            "instance",
            "category",
            "sample_data",
            "calibrated_sensor",
            "sensor",
        )
    }


def _raw_category(raw, ann_token: str) -> str:
    inst = raw["instance"][raw["sample_annotation"][ann_token]["instance_token"]]
    return raw["category"][inst["category_token"]]["name"]


def test_is_a_sample_source_with_two_keyframes(src, samples):
    assert isinstance(src, SampleSource)
    assert len(src) == 2 and tuple(src.sample_tokens) == TOKENS
    assert [s.token for s in samples] == list(TOKENS)
    assert [s.scene for s in samples] == ["scene-0061", "scene-trainval-e7ef871f"]
    # README: 34,688 and 34,720 points; 6 native 1600x900 images.
    assert [len(s.points) for s in samples] == [34688, 34720]
    for s in samples:
        assert s.points.dtype == np.float32 and s.points.shape[1] == 5
        assert s.images.shape == (6, 900, 1600, 3) and s.images.dtype == np.uint8
        assert s.cam_names == CAMERAS and s.image_valid.all()
        assert not s.night  # descriptions are "A: one real keyframe", "B: ..."


def test_points_and_images_are_the_files(src, samples, raw, nusc_mini2):
    s = samples[0]
    by_channel = {}
    for sd in raw["sample_data"].values():
        if sd["sample_token"] == s.token and sd["is_key_frame"]:
            channel = raw["sensor"][raw["calibrated_sensor"][sd["calibrated_sensor_token"]]["sensor_token"]][
                "channel"
            ]
            by_channel[channel] = sd
    pts = np.fromfile(nusc_mini2 / by_channel["LIDAR_TOP"]["filename"], dtype=np.float32).reshape(-1, 5)
    np.testing.assert_array_equal(s.points, pts)
    assert s.timestamp == by_channel["LIDAR_TOP"]["timestamp"]
    for i, cam in enumerate(CAMERAS):
        assert s.cam_timestamps[i] == by_channel[cam]["timestamp"]
    img = np.asarray(Image.open(nusc_mini2 / by_channel["CAM_BACK"]["filename"]).convert("RGB"))
    np.testing.assert_array_equal(s.images[CAMERAS.index("CAM_BACK")], img)


def test_annotation_counts_and_detection_subset(src, samples, raw):
    # README: 69 and 37 boxes (all categories).
    for i, n in enumerate((69, 37)):
        anns = src.annotations(i)
        assert len(anns) == n == REF["samples"][i]["num_annotations"]
        assert {a.token for a in anns} == set(REF["samples"][i]["annotations"])
        cats = [_raw_category(raw, a.token) for a in anns]
        assert [a.category for a in anns] == cats
        expected = [CLASS_TO_ID[CATEGORY_TO_CLASS[c]] for c in cats if c in CATEGORY_TO_CLASS]
        assert samples[i].labels.tolist() == expected
        assert len(expected) == (68, 37)[i]  # scene-0061 has one movable_object.debris
        det = [a for a in anns if a.detection_class is not None]
        np.testing.assert_array_equal(samples[i].boxes, np.stack([a.box for a in det]))
        assert samples[i].num_lidar_pts.tolist() == [
            raw["sample_annotation"][a.token]["num_lidar_pts"] for a in det
        ]
        assert samples[i].num_radar_pts.tolist() == [
            raw["sample_annotation"][a.token]["num_radar_pts"] for a in det
        ]
        # README: attribute_tokens are empty -> -1.
        assert (samples[i].attributes == -1).all()


def test_instance_ids_are_instance_table_indices(src, samples, nusc_mini2, raw):
    order = [r["token"] for r in json.loads((nusc_mini2 / "v1.0-mini" / "instance.json").read_text())]
    for i, s in enumerate(samples):
        det = [a for a in src.annotations(i) if a.detection_class is not None]
        assert s.instance_ids.tolist() == [
            order.index(raw["sample_annotation"][a.token]["instance_token"]) for a in det
        ]


def test_boxes_match_devkit_lidar_frame(src):
    for i in range(2):
        ref = REF["samples"][i]["annotations"]
        for a in src.annotations(i):
            r = ref[a.token]
            np.testing.assert_allclose(a.box[:3], r["center_lidar"], atol=1e-6)
            np.testing.assert_allclose(a.box[[4, 3, 5]], r["wlh"], atol=1e-9)
            d = (a.box[6] - r["yaw_lidar"] + np.pi) % (2 * np.pi) - np.pi
            assert abs(d) < 1e-7


def test_velocity_is_nan_as_in_devkit(src, samples):
    # Single-keyframe scenes: the devkit's box_velocity is NaN for every box.
    for i in range(2):
        ref = REF["samples"][i]["annotations"]
        for a in src.annotations(i):
            assert all(v is None for v in ref[a.token]["velocity_global"])
            assert np.isnan(a.velocity_global).all()
        assert np.isnan(samples[i].boxes[:, 7:9]).all()


def test_projected_centres_match_devkit(src, samples):
    pairs = 0
    for i, s in enumerate(samples):
        ref = REF["samples"][i]["annotations"]
        for a in src.annotations(i):
            for c, cam in enumerate(CAMERAS):
                lidar2cam = np.linalg.inv(s.cam2lidar[c])
                p = lidar2cam[:3, :3] @ a.box[:3] + lidar2cam[:3, 3]
                if cam in ref[a.token]["pixels"]:
                    uvw = s.intrinsics[c] @ p
                    np.testing.assert_allclose(uvw[:2] / uvw[2], ref[a.token]["pixels"][cam], atol=1e-3)
                    pairs += 1
                else:
                    assert p[2] <= 0, f"{a.token} is in front of {cam} here but not in the devkit"
    assert pairs == 215 + 110


def test_points_in_boxes_match_table_and_devkit(src, samples):
    for i, s in enumerate(samples):
        anns = src.annotations(i)
        boxes = np.stack([a.box for a in anns])
        ours = points_in_boxes(s.points, boxes).sum(1)
        table = np.array([a.num_lidar_pts for a in anns])
        devkit = np.array([REF["samples"][i]["annotations"][a.token]["points_in_box"] for a in anns])
        np.testing.assert_array_equal(ours, devkit)
        # README: 88% / 86% exact with the devkit, all within max(2, 10%); sums 994/1009, 1530/1541.
        assert (ours == table).mean() >= 0.85
        assert np.all(np.abs(ours - table) <= np.maximum(2, 0.1 * table))
        assert ours.sum() == (994, 1530)[i] and table.sum() == (1009, 1541)[i]


def test_points_in_boxes_independent_shapely_count(src, samples):
    """Count with shapely on the devkit's boxes (centre, wlh, yaw), not on ours."""
    for i, s in enumerate(samples):
        ref = REF["samples"][i]["annotations"]
        anns = src.annotations(i)
        ours = points_in_boxes(s.points, np.stack([a.box for a in anns])).sum(1)
        x, y, z = (s.points[:, k].astype(np.float64) for k in range(3))
        for a, n in zip(anns, ours):
            r = ref[a.token]
            (cx, cy, cz), (w, l, h), yaw = r["center_lidar"], r["wlh"], r["yaw_lidar"]
            local = [(l / 2, w / 2), (-l / 2, w / 2), (-l / 2, -w / 2), (l / 2, -w / 2)]
            c, sn = np.cos(yaw), np.sin(yaw)
            poly = shapely.Polygon([(cx + c * u - sn * v, cy + sn * u + c * v) for u, v in local])
            in_z = np.abs(z - cz) <= h / 2
            count = int(shapely.intersects_xy(poly, x[in_z], y[in_z]).sum())
            assert abs(count - n) <= 1  # boundary points may fall either way in floating point


def test_velocities_roundtrip_to_global(samples):
    # NaN here, but the conversion must keep NaN where the devkit has NaN and not invent values.
    for s in samples:
        g = lidar_to_nusc(s.boxes, s.lidar2global)
        assert np.isnan(g["velocity"]).all()


def test_cam2lidar_uses_each_cameras_own_ego_pose(src, samples, raw):
    """Taking the LiDAR's ego pose for a camera (a common shortcut) moves the projected centres
    by pixels away from the devkit's; the reader's chain matches it (previous test)."""
    s = samples[0]
    ref = REF["samples"][0]["annotations"]
    c = CAMERAS.index("CAM_FRONT")
    cam_sd = next(
        sd
        for sd in raw["sample_data"].values()
        if sd["sample_token"] == s.token and "/CAM_FRONT/" in sd["filename"]
    )
    cs = raw["calibrated_sensor"][cam_sd["calibrated_sensor_token"]]
    cam2ego = make_transform(quat_to_matrix(np.array(cs["rotation"])), cs["translation"])
    shortcut = np.linalg.inv(s.lidar2ego) @ cam2ego
    worst = 0.0
    for a in src.annotations(0):
        if "CAM_FRONT" in ref[a.token]["pixels"]:
            p = np.linalg.inv(shortcut) @ np.append(a.box[:3], 1.0)
            uvw = s.intrinsics[c] @ p[:3]
            worst = max(worst, float(np.abs(uvw[:2] / uvw[2] - ref[a.token]["pixels"]["CAM_FRONT"]).max()))
    # ~150 px for the nearest box on mini2: the ego moves between camera and LiDAR capture.
    assert worst > 2.0


def test_lagged_is_unavailable_on_mini2(src):
    for modality in ("camera", "lidar"):
        with pytest.raises(TemporalLagUnavailable) as e:
            src.lagged(0, 0.1, modality)
        msg = str(e.value)
        assert "sweeps" in msg and "prev chain is empty" in msg and TOKENS[0] in msg
    # A lag of 0 is the keyframe itself.
    s = src.lagged(1, 0.0, "camera")
    np.testing.assert_array_equal(s.images, src[1].images)


def test_num_sweeps_without_sweeps_warns_and_keeps_the_keyframe(nusc_mini2, samples):
    src = NuScenesSource(nusc_mini2, "v1.0-mini", num_sweeps=9)
    with pytest.warns(UserWarning, match="only 0 previous sweeps"):
        s = src[0]
    np.testing.assert_array_equal(s.points, samples[0].points)
