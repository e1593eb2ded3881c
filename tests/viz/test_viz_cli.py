"""``contrastalign-viz`` writes recordings that ``rerun rrd verify`` accepts and that read back
with points, 6 images and boxes, from the synthetic world and from real nuScenes frames."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rrd_utils import column_values, entity_components, rrd_verify

from contrastalign.classes import CAMERAS


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else shutil.which(name)


def _check_recording(path: Path, n: int):
    assert rrd_verify(path, _bin("rerun")).returncode == 0
    ents = entity_components(path)
    assert "Points3D:positions" in ents["/world/lidar"]
    for cam in CAMERAS:
        comps = ents[f"/world/cams/{cam}"]
        assert "Pinhole:image_from_camera" in comps
        assert {"Image:buffer", "EncodedImage:blob"} & comps
    assert "Boxes3D:centers" in ents["/world/gt"]
    frames = column_values(path, "/world/lidar", "Points3D:positions")
    assert len(frames) == n
    assert all(len(np.asarray(f)) > 1000 for f in frames)
    boxes = column_values(path, "/world/gt", "Boxes3D:centers")
    assert len(boxes) == n and sum(len(b) for b in boxes) > 0


def test_viz_synthetic(tmp_path):
    out = tmp_path / "viz.rrd"
    r = subprocess.run(
        [_bin("contrastalign-viz"), "data=synthetic", "n=4", f"out={out}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    _check_recording(out, 4)


def test_viz_nuscenes(tmp_path, nusc_mini2):
    out = tmp_path / "nus.rrd"
    r = subprocess.run(
        [_bin("contrastalign-viz"), "data=nuscenes", f"data.root={nusc_mini2}", "n=2", f"out={out}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    _check_recording(out, 2)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["data=nuscenes", "data.root=/nonexistent/nuscenes"], "/nonexistent/nuscenes"),
        (["data.typo=1"], "typo"),
        (["n=abc"], "n must be an integer"),
    ],
)
def test_viz_bad_input_is_refused_clearly(tmp_path, args, needle):
    r = subprocess.run(
        [_bin("contrastalign-viz"), *args, f"out={tmp_path / 'x.rrd'}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode != 0
    assert needle in r.stderr
    assert not (tmp_path / "x.rrd").exists()
