"""Data faults: bad LiDAR values are dropped and counted, a missing camera is zero-filled only
when asked and then ignored by the model, broken calibration is refused naming the camera.

Missing root / version folder / table / sensor file, truncated ``.pcd.bin`` and unreadable
images are tested in ``tests/data/test_nuscenes_errors.py`` (listed in docs/reliability.md).
Broken datasets are built under ``tmp_path`` from copies of the mini2 tables and symlinks to its
sensor files; a file under test is replaced, never edited, so the shared folder is untouched.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import make_sample
from nusc_copy import copy_nuscenes

from contrastalign.classes import CAMERAS
from contrastalign.config.compose import compose_config
from contrastalign.data.collate import Batch, collate
from contrastalign.data.dataset import build_dataset
from contrastalign.data.nuscenes import (
    MissingImageWarning,
    NonFinitePointsWarning,
    NuScenesFormatError,
    NuScenesMissingError,
    NuScenesSource,
    load_points,
)
from contrastalign.data.sample import SampleError
from contrastalign.models.detector import build_detector

VERSION = "v1.0-mini"
TOKEN0 = "ca9a282c9e77460f8360f564131a8af5"
# The model input and BEV grid of tests/engine/ca_run_helpers.TINY (the nuScenes schema has no
# num_train / num_val, so only the sizes are taken).
SIZES = [
    "image.height=64",
    "image.width=176",
    "grid.xbound=[-51.2,51.2,1.6]",
    "grid.ybound=[-51.2,51.2,1.6]",
    "grid.dbound=[1.0,52.0,2.0]",
]


def _mini2_copy(src: Path, dst: Path) -> Path:
    return copy_nuscenes(src, dst, VERSION)


@pytest.fixture
def copy(nusc_mini2, tmp_path) -> Path:
    return _mini2_copy(nusc_mini2, tmp_path / "nusc")


def _replace(root: Path, rel: str, data: bytes) -> Path:
    path = root / rel
    path.unlink()  # the symlink: the shared file stays as it is
    path.write_bytes(data)
    return path


# ----------------------------------------------------------------------------- LiDAR values
def test_non_finite_points_are_dropped_with_a_counted_warning(copy):
    rel = NuScenesSource(copy, VERSION).sensor_files(0)["LIDAR_TOP"].relative_to(copy)
    original = np.fromfile(copy / rel, dtype=np.float32).reshape(-1, 5)
    bad_rows = [3, 100, 2000, 34000]
    corrupted = original.copy()
    corrupted[3, 0] = np.nan
    corrupted[100, 2] = np.inf
    corrupted[2000, 3] = -np.inf  # a bad intensity counts too: Sample needs every value finite
    corrupted[34000, :] = np.nan
    path = _replace(copy, str(rel), corrupted.tobytes())

    with pytest.warns(NonFinitePointsWarning) as record:
        sample = NuScenesSource(copy, VERSION)[0]
    (w,) = [r for r in record if issubclass(r.category, NonFinitePointsWarning)]
    assert str(w.message) == (
        f"LiDAR file {path}: dropped {len(bad_rows)} of {len(original)} points with NaN or inf values"
    )
    # Keyframe points are in the LiDAR frame as stored: the survivors, in file order.
    np.testing.assert_array_equal(sample.points, np.delete(original, bad_rows, axis=0))
    # The low-level reader stays strict unless asked (tests/data/test_nuscenes_errors.py).
    with pytest.raises(NuScenesFormatError, match="4 non-finite points"):
        load_points(path)
    with pytest.raises(ValueError, match="non_finite must be 'raise' or 'drop'"):
        load_points(path, non_finite="keep")


def test_an_all_non_finite_cloud_becomes_an_empty_sample(copy, nusc_mini2):
    rel = NuScenesSource(copy, VERSION).sensor_files(0)["LIDAR_TOP"].relative_to(copy)
    n = (copy / rel).stat().st_size // 20
    _replace(copy, str(rel), np.full((n, 5), np.nan, np.float32).tobytes())
    with pytest.warns(NonFinitePointsWarning, match=f"dropped {n} of {n} points"):
        sample = NuScenesSource(copy, VERSION)[0]
    assert sample.points.shape == (0, 5)
    intact = NuScenesSource(nusc_mini2, VERSION)[0]
    np.testing.assert_array_equal(sample.boxes, intact.boxes)  # the annotations do not need the points


def test_sample_refuses_non_finite_points_a_source_did_not_drop():
    with pytest.raises(SampleError, match=r"'points' has 1 non-finite rows; drop them before building"):
        make_sample().replace(points=np.array([[0, 0, 0, 1, 0], [np.inf, 0, 0, 1, 0]], np.float32))


# ----------------------------------------------------------------------------- calibration
@pytest.mark.parametrize("name", ["intrinsics", "cam2lidar", "post_rot"])
@pytest.mark.parametrize("cam", [0, 4])
def test_non_invertible_calibration_names_field_and_camera(name, cam):
    s = make_sample()
    value = getattr(s, name).copy()
    value[cam, 1] = 0.0  # a zero row: rank-deficient
    with pytest.raises(SampleError) as e:
        s.replace(**{name: value})
    msg = str(e.value)
    assert f"'{name}' for {CAMERAS[cam]} is not invertible" in msg and "check its calibration" in msg
    assert "test-0" in msg


# ----------------------------------------------------------------------------- missing camera
def _nuscenes_overrides(root: Path, *extra: str) -> list[str]:
    return ["data=nuscenes", f"data.root={root}", f"data.version={VERSION}", *SIZES, *extra]


def test_missing_image_is_an_error_unless_zero_fill_is_asked(copy):
    """The CLI path (build_dataset from the config): a clear error by default."""
    rel = NuScenesSource(copy, VERSION).sensor_files(0)["CAM_BACK"].relative_to(copy)
    (copy / rel).unlink()
    ds = build_dataset(compose_config(_nuscenes_overrides(copy)), "val", train=False)
    with pytest.raises(
        NuScenesMissingError, match=rf"CAM_BACK image {re.escape(str(copy / rel))} does not exist.*zero_fill"
    ):
        ds[0]


def _clone_batch(batch):
    def clone(v):
        if isinstance(v, torch.Tensor):
            return v.clone()
        if isinstance(v, list) and v and isinstance(v[0], torch.Tensor):
            return [t.clone() for t in v]
        return v

    return Batch(**{f.name: clone(getattr(batch, f.name)) for f in dataclasses.fields(Batch)})


CAMERA_FUSIONS = ["concat", "camera_only", "graphbev", "instances_only", "contrastalign"]


@pytest.fixture(scope="module")
def zero_filled_batch(nusc_mini2, tmp_path_factory):
    """(overrides, batch, camera index): mini2 keyframe 0 with CAM_FRONT_LEFT unreadable and
    ``data.zero_fill_missing_images=true``, through the dataset's resize and collate."""
    root = _mini2_copy(nusc_mini2, tmp_path_factory.mktemp("zf") / "nusc")
    rel = NuScenesSource(root, VERSION).sensor_files(0)["CAM_FRONT_LEFT"].relative_to(root)
    _replace(root, str(rel), b"not a jpeg")
    overrides = _nuscenes_overrides(root, "data.zero_fill_missing_images=true")
    ds = build_dataset(compose_config(overrides), "val", train=False)
    with pytest.warns(MissingImageWarning, match="CAM_FRONT_LEFT image .* zero-filled"):
        sample = ds[0]
    return overrides, collate([sample]), CAMERAS.index("CAM_FRONT_LEFT")


def test_zero_filled_camera_is_flagged(zero_filled_batch):
    _, batch, c = zero_filled_batch
    assert batch.image_valid[0].tolist() == [i != c for i in range(6)]
    assert not batch.images[0, c].any() and batch.images[0, (c + 1) % 6].any()


@pytest.mark.parametrize("fusion", CAMERA_FUSIONS)
def test_model_ignores_the_zero_filled_camera(zero_filled_batch, fusion):
    """Whatever the invalid camera's pixels and calibration say, the camera BEV and the
    detections are the same (evaluation mode: batch statistics would mix cameras in training)."""
    overrides, batch, c = zero_filled_batch
    cfg = compose_config([*overrides, f"fusion={fusion}"])
    torch.manual_seed(0)
    model = build_detector(cfg).eval()
    other = _clone_batch(batch)
    other.images[:, c] = torch.rand_like(other.images[:, c])
    other.cam2lidar[:, c, :3, 3] += torch.tensor([3.0, -2.0, 0.5])
    with torch.no_grad():
        dets_a, aux_a = model(batch)
        dets_b, aux_b = model(other)
        # Control: the same edits on a valid camera do change the camera BEV.
        valid = _clone_batch(batch)
        v = (c + 1) % 6
        valid.images[:, v] = torch.rand_like(valid.images[:, v])
        _, aux_v = model(valid)
    torch.testing.assert_close(aux_b["camera"], aux_a["camera"], rtol=0, atol=0)
    assert not torch.equal(aux_v["camera"], aux_a["camera"]), "the control edit changed nothing"
    for a, b in zip(dets_a, dets_b, strict=True):
        torch.testing.assert_close(b.boxes, a.boxes, rtol=0, atol=0)
        torch.testing.assert_close(b.scores, a.scores, rtol=0, atol=0)
        assert torch.isfinite(a.boxes).all() and torch.isfinite(a.scores).all()


def test_zero_fill_warning_names_each_missing_camera_once_per_sample(copy):
    src = NuScenesSource(copy, VERSION, zero_fill_missing_images=True)
    files = src.sensor_files(0)
    for cam in ("CAM_FRONT", "CAM_BACK_RIGHT"):
        _replace(copy, str(files[cam].relative_to(copy)), b"")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = src[0]
    msgs = [str(w.message) for w in caught if issubclass(w.category, MissingImageWarning)]
    assert len(msgs) == 2 and all(f"sample '{TOKEN0}'" in m for m in msgs)
    assert any("CAM_FRONT image" in m for m in msgs) and any("CAM_BACK_RIGHT image" in m for m in msgs)
    assert s.image_valid.tolist() == [c not in ("CAM_FRONT", "CAM_BACK_RIGHT") for c in CAMERAS]
