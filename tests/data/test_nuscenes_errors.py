"""Bad input to the nuScenes reader: each failure names the path or field and says what to do.

Broken datasets are built under ``tmp_path``: copies of the mini2 tables (editable) and
symlinks to its sensor files, with the file under test replaced. The shared folder is never
modified."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from nusc_copy import copy_nuscenes

from contrastalign.classes import CAMERAS
from contrastalign.data.nuscenes import (
    MissingImageWarning,
    NuScenesFormatError,
    NuScenesMissingError,
    NuScenesSource,
    load_points,
)

VERSION = "v1.0-mini"
TOKEN0 = "ca9a282c9e77460f8360f564131a8af5"


def _copy(src: Path, dst: Path) -> Path:
    return copy_nuscenes(src, dst, VERSION)


@pytest.fixture
def copy(nusc_mini2, tmp_path) -> Path:
    return _copy(nusc_mini2, tmp_path / "nusc")


def _edit(root: Path, table: str, fn) -> None:
    path = root / VERSION / f"{table}.json"
    rows = json.loads(path.read_text())
    fn(rows)
    path.write_text(json.dumps(rows))


def _sd(root: Path, channel: str, sample: str = TOKEN0) -> dict:
    rows = json.loads((root / VERSION / "sample_data.json").read_text())
    return next(r for r in rows if r["sample_token"] == sample and f"/{channel}/" in r["filename"])


def _replace_file(root: Path, rel: str, data: bytes | None) -> Path:
    path = root / rel
    path.unlink()
    if data is not None:
        path.write_bytes(data)
    return path


# ----------------------------------------------------------------- folders and tables
def test_missing_root(tmp_path):
    with pytest.raises(NuScenesMissingError, match="nope.*data.root") as e:
        NuScenesSource(tmp_path / "nope", VERSION)
    assert isinstance(e.value, FileNotFoundError)


def test_missing_version_lists_the_versions_found(nusc_mini2):
    with pytest.raises(NuScenesMissingError, match=r"v1\.0-trainval.*\['v1\.0-mini'\].*data\.version"):
        NuScenesSource(nusc_mini2, "v1.0-trainval")


def test_missing_table(copy):
    (copy / VERSION / "ego_pose.json").unlink()
    with pytest.raises(NuScenesMissingError, match=r"ego_pose\.json is missing.*needs attribute\.json"):
        NuScenesSource(copy, VERSION)


def test_table_not_json(copy):
    (copy / VERSION / "scene.json").write_text("[{")
    with pytest.raises(NuScenesFormatError, match=r"scene\.json is not valid JSON"):
        NuScenesSource(copy, VERSION)


def test_table_not_a_list(copy):
    (copy / VERSION / "log.json").write_text("{}")
    with pytest.raises(NuScenesFormatError, match=r"log\.json must hold a JSON list"):
        NuScenesSource(copy, VERSION)


def test_record_missing_a_field(copy):
    _edit(copy, "sample_data", lambda rows: rows[3].pop("timestamp"))
    with pytest.raises(
        NuScenesFormatError, match=r"sample_data\.json: record 3 lacks field\(s\) \['timestamp'\]"
    ):
        NuScenesSource(copy, VERSION)


def test_dangling_token_names_table_and_referrer(copy):
    sd = _sd(copy, "LIDAR_TOP")

    def drop_pose(rows):
        rows[:] = [r for r in rows if r["token"] != sd["ego_pose_token"]]

    _edit(copy, "ego_pose", drop_pose)
    src = NuScenesSource(copy, VERSION)
    with pytest.raises(
        NuScenesFormatError, match=rf"ego_pose\.json has no record.*referenced by sample_data '{sd['token']}'"
    ):
        src[0]


def test_missing_keyframe_camera(copy):
    sd = _sd(copy, "CAM_BACK")
    _edit(copy, "sample_data", lambda rows: rows.remove(next(r for r in rows if r["token"] == sd["token"])))
    with pytest.raises(
        NuScenesFormatError, match=rf"sample '{TOKEN0}'.*no keyframe sample_data for CAM_BACK"
    ):
        NuScenesSource(copy, VERSION)[0]


# ----------------------------------------------------------------- sensor files
def test_missing_lidar_file(copy):
    path = _replace_file(copy, _sd(copy, "LIDAR_TOP")["filename"], None)
    with pytest.raises(
        NuScenesMissingError, match=rf"LiDAR file {re.escape(str(path))} does not exist.*samples"
    ):
        NuScenesSource(copy, VERSION)[0]


def test_truncated_lidar_file(copy, nusc_mini2):
    rel = _sd(copy, "LIDAR_TOP")["filename"]
    data = (nusc_mini2 / rel).read_bytes()[:1007]
    path = _replace_file(copy, rel, data)
    with pytest.raises(
        NuScenesFormatError, match=rf"LiDAR file {re.escape(str(path))} has 1007 bytes.*multiple of 20"
    ):
        NuScenesSource(copy, VERSION)[0]


def test_empty_lidar_file(tmp_path):
    path = tmp_path / "x.pcd.bin"
    path.write_bytes(b"")
    with pytest.raises(NuScenesFormatError, match="has 0 bytes"):
        load_points(path)


def test_non_finite_lidar_points(tmp_path):
    path = tmp_path / "x.pcd.bin"
    pts = np.ones((4, 5), dtype=np.float32)
    pts[2, 1] = np.nan
    pts.tofile(path)
    with pytest.raises(NuScenesFormatError, match="1 non-finite points"):
        load_points(path)


@pytest.mark.parametrize("kind", ["missing", "garbage", "truncated"])
def test_unreadable_image_raises_naming_the_file(copy, nusc_mini2, kind):
    rel = _sd(copy, "CAM_BACK")["filename"]
    data = {"missing": None, "garbage": b"not a jpeg", "truncated": (nusc_mini2 / rel).read_bytes()[:5000]}[
        kind
    ]
    path = _replace_file(copy, rel, data)
    err = NuScenesMissingError if kind == "missing" else NuScenesFormatError
    with pytest.raises(err, match=rf"CAM_BACK image {re.escape(str(path))}.*zero_fill_missing_images"):
        NuScenesSource(copy, VERSION)[0]


def test_unreadable_image_zero_filled_when_asked(copy):
    _replace_file(copy, _sd(copy, "CAM_FRONT_LEFT")["filename"], b"not a jpeg")
    src = NuScenesSource(copy, VERSION, zero_fill_missing_images=True)
    with pytest.warns(MissingImageWarning, match=rf"sample '{TOKEN0}': CAM_FRONT_LEFT image .* zero-filled"):
        s = src[0]
    c = CAMERAS.index("CAM_FRONT_LEFT")
    assert s.image_valid.tolist() == [i != c for i in range(6)]
    assert s.images.shape == (6, 900, 1600, 3) and not s.images[c].any()
    assert s.images[(c + 1) % 6].any()


# ----------------------------------------------------------------- calibration and annotations
def _cs_of(root: Path, channel: str) -> str:
    return _sd(root, channel)["calibrated_sensor_token"]


def test_non_invertible_intrinsics_name_camera_and_sample(copy):
    cs = _cs_of(copy, "CAM_FRONT_LEFT")

    def singular(rows):
        next(r for r in rows if r["token"] == cs)["camera_intrinsic"] = [[0, 0, 0], [0, 0, 0], [0, 0, 1]]

    _edit(copy, "calibrated_sensor", singular)
    with pytest.raises(
        NuScenesFormatError, match=rf"intrinsics of CAM_FRONT_LEFT for sample '{TOKEN0}'.*not invertible"
    ):
        NuScenesSource(copy, VERSION)[0]


def test_intrinsics_of_wrong_shape(copy):
    cs = _cs_of(copy, "CAM_BACK_RIGHT")
    _edit(
        copy,
        "calibrated_sensor",
        lambda rows: next(r for r in rows if r["token"] == cs).update(camera_intrinsic=[]),
    )
    with pytest.raises(
        NuScenesFormatError, match=r"CAM_BACK_RIGHT of sample .*'camera_intrinsic' has shape \(0,\)"
    ):
        NuScenesSource(copy, VERSION)[0]


def test_zero_quaternion(copy):
    pose = _sd(copy, "CAM_FRONT")["ego_pose_token"]
    _edit(
        copy,
        "ego_pose",
        lambda rows: next(r for r in rows if r["token"] == pose).update(rotation=[0, 0, 0, 0]),
    )
    with pytest.raises(
        NuScenesFormatError, match=rf"ego_pose record '{pose}': 'rotation' is the zero quaternion"
    ):
        NuScenesSource(copy, VERSION)[0]


def test_two_attributes_are_refused(copy):
    def two(rows):
        rows[0]["attribute_tokens"] = ["152d6d2e603dab39a7c7924b426cd505", "d38842a1e78c074e6e7c496c468a077d"]

    _edit(copy, "sample_annotation", two)
    with pytest.raises(NuScenesFormatError, match="has 2 attribute_tokens"):
        NuScenesSource(copy, VERSION)[0]


def test_attribute_is_read(copy):
    def one(rows):
        rows[0]["attribute_tokens"] = ["450de4031bff44023c1eab4534b6f0d3"]  # pedestrian.standing
        return rows[0]["token"]

    _edit(copy, "sample_annotation", one)
    src = NuScenesSource(copy, VERSION)
    ann = src.annotations(0)[0]
    assert ann.attribute == "pedestrian.standing"
    assert src[0].attributes[0] == 2  # classes.ATTRIBUTES index


def test_bad_size(copy):
    _edit(copy, "sample_annotation", lambda rows: rows[1].update(size=[0.5, 0.0, 1.0]))
    with pytest.raises(NuScenesFormatError, match=r"'size' must be 3 positive numbers"):
        NuScenesSource(copy, VERSION)[0]


def test_bad_constructor_arguments(nusc_mini2):
    with pytest.raises(ValueError, match="num_sweeps"):
        NuScenesSource(nusc_mini2, VERSION, num_sweeps=-1)
    with pytest.raises(ValueError, match="missing_scenes"):
        NuScenesSource(nusc_mini2, VERSION, missing_scenes="maybe")
    with pytest.raises(ValueError, match="scene-9999"):
        NuScenesSource(nusc_mini2, VERSION, scenes=["scene-0061", "scene-9999"])


def test_official_split_over_a_partial_trainval(nusc_mini2, tmp_path):
    """v1.0-trainval with null scene lists uses the devkit split, over the scenes present."""
    from contrastalign.config.compose import compose_config

    root = tmp_path / "nusc"
    _copy(nusc_mini2, root)
    (root / VERSION).rename(root / "v1.0-trainval")
    cfg = compose_config(["data=nuscenes", f"data.root={root}", "data.version=v1.0-trainval"])
    train = NuScenesSource.from_config(cfg.data, "train")
    assert train.scene_names == ["scene-0061"]  # in the official train list
    with pytest.raises(ValueError, match="none of the 150 requested scenes"):
        NuScenesSource.from_config(cfg.data, "val")
    assert len(NuScenesSource.from_config(cfg.data, "all")) == 2
