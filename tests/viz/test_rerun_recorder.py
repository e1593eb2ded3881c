"""A recording of a Sample reads back with points, 6 camera images + pinholes, and boxes."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
from factories import make_sample
from rrd_utils import column_values, entity_components, rrd_verify

from contrastalign.classes import CAMERAS
from contrastalign.viz.rerun import RerunRecorder, camera_image_from_camera


def _rerun_bin() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def test_sample_recording_reads_back(tmp_path):
    s = make_sample(seed=2, n_boxes=5)
    path = tmp_path / "s.rrd"
    rec = RerunRecorder(path)
    rec.log_sample(s, frame=0)
    rec.log_bev("fused", np.random.default_rng(0).random((4, 32, 32)))
    rec.set_step(1)
    rec.log_scalar("train/loss", 1.5)
    rec.close()
    ents = entity_components(path)
    assert "Points3D:positions" in ents["/world/lidar"]
    for cam in CAMERAS:
        assert (
            "Image:buffer" in ents[f"/world/cams/{cam}"] or "EncodedImage:blob" in ents[f"/world/cams/{cam}"]
        )
        assert "Pinhole:image_from_camera" in ents[f"/world/cams/{cam}"]
    assert "Boxes3D:half_sizes" in ents["/world/gt"]
    assert "Scalars:scalars" in ents["/train/loss"]
    half = np.array(column_values(path, "/world/gt", "Boxes3D:half_sizes")[0])
    np.testing.assert_allclose(half * 2, s.boxes[:, 3:6], rtol=1e-5)
    pts = np.array(column_values(path, "/world/lidar", "Points3D:positions")[0])
    assert pts.shape == (len(s.points), 3)
    assert rrd_verify(path, _rerun_bin()).returncode == 0


def test_pinhole_of_augmented_image():
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    R = np.eye(3)
    R[:2, :2] = [[-0.5, 0], [0, 0.5]]
    t = np.array([60.0, -3.0, 0.0])
    P = camera_image_from_camera(K, R, t)
    x = np.array([0.3, -0.2, 4.0])
    uv = K @ x
    uv = uv[:2] / uv[2]
    expected = R[:2, :2] @ uv + t[:2]
    got = P @ x
    np.testing.assert_allclose(got[:2] / got[2], expected)


def _timeline_values(path, entity: str, timeline: str) -> list:
    import rerun.chunk as rc

    vals = []
    for chunk in rc.RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        if chunk.entity_path == entity and timeline in rb.schema.names:
            vals += rb.column(timeline).to_pylist()
    return vals


def test_nuscenes_frames_sit_on_a_timestamp_timeline(tmp_path, nusc_mini2):
    from contrastalign.data.nuscenes import NuScenesSource

    src = NuScenesSource(nusc_mini2, "v1.0-mini")
    path = tmp_path / "n.rrd"
    rec = RerunRecorder(path)
    for i in range(len(src)):
        rec.log_sample(src[i], frame=i)
    rec.close()
    got = _timeline_values(path, "/world/lidar", "timestamp")
    want = [np.datetime64(int(src[i].timestamp), "us") for i in range(len(src))]
    assert [np.datetime64(v, "us") for v in got] == want
    assert all(
        np.datetime64("2018-01-01") < w < np.datetime64("2019-01-01") for w in want
    )  # nuScenes' 2018 drives


def test_blueprint_shows_train_val_and_eval_scalars(tmp_path):
    import rerun.chunk as rc

    path = tmp_path / "b.rrd"
    RerunRecorder(path).close()
    reader = rc.RrdReader(str(path))
    origins = set()
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins.update(
                o for row in rb.column("ViewBlueprint:space_origin").to_pylist() for o in (row or [])
            )
    assert {"train", "val", "eval", "world", "bev/fused"} <= origins
