"""Reference values from nuscenes-devkit for the reader's tests (``tests/data/test_nuscenes*.py``).

For each dataset it loads with the devkit, it writes, per annotation: the devkit's box in the
LiDAR frame (``get_sample_data`` on LIDAR_TOP), ``box_velocity``, the ``points_in_box`` count on
the keyframe's ``.pcd.bin``; and, for every (box, camera) whose centre is in front of the
camera (z > 0 in the devkit's camera-frame box), the ``view_points`` pixel of the centre.

Datasets:
- ``mini2``: ``../shared/data/nuscenes-mini2`` (two real keyframes) -> ``mini2_reference.json``;
- ``synthetic``: the tiny sweep-chain dataset of ``tests/data/devkit_reference/synthetic_nuscenes.py``
  (prev/next annotations, so velocities are defined) -> ``synthetic_reference.json``.

Run in a venv outside the repo (the devkit pins numpy<2)::

    python3 -m venv /tmp/devkit-venv
    /tmp/devkit-venv/bin/pip install nuscenes-devkit==1.2.0 "opencv-python-headless<4.12"
    /tmp/devkit-venv/bin/python tools/devkit_reference/make_projection_reference.py
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import BoxVisibility, points_in_box, view_points

REPO = Path(__file__).resolve().parents[2]
REF_DIR = REPO / "tests" / "data" / "devkit_reference"
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def _floats(a) -> list[float | None]:
    return [None if not np.isfinite(x) else float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def reference(root: Path, version_name: str) -> dict:
    nusc = NuScenes(version=version_name, dataroot=str(root), verbose=False)
    samples = []
    for sample in nusc.sample:
        lidar_token = sample["data"]["LIDAR_TOP"]
        pc = LidarPointCloud.from_file(nusc.get_sample_data_path(lidar_token))
        _, lidar_boxes, _ = nusc.get_sample_data(lidar_token, box_vis_level=BoxVisibility.NONE)
        anns = {}
        for box in lidar_boxes:
            anns[box.token] = {
                "category": box.name,
                "center_lidar": _floats(box.center),
                "wlh": _floats(box.wlh),
                "yaw_lidar": float(quaternion_yaw(box.orientation)),
                "velocity_global": _floats(nusc.box_velocity(box.token)),
                "points_in_box": int(points_in_box(box, pc.points[:3, :]).sum()),
                "pixels": {},
            }
        for cam in CAMERAS:
            _, cam_boxes, K = nusc.get_sample_data(sample["data"][cam], box_vis_level=BoxVisibility.NONE)
            for box in cam_boxes:
                if box.center[2] > 0:
                    uv = view_points(box.center.reshape(3, 1), np.asarray(K), normalize=True)[:2, 0]
                    anns[box.token]["pixels"][cam] = _floats(uv)
        samples.append(
            {"token": sample["token"], "num_annotations": len(sample["anns"]), "annotations": anns}
        )
    return {"version": version_name, "samples": samples}


def _load_builder():
    path = REF_DIR / "synthetic_nuscenes.py"
    spec = importlib.util.spec_from_file_location("synthetic_nuscenes", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mini2", type=Path, default=REPO.parent / "shared" / "data" / "nuscenes-mini2")
    args = ap.parse_args()
    meta = {
        "generator": "tools/devkit_reference/make_projection_reference.py",
        "devkit": version("nuscenes-devkit"),
    }

    out = {**meta, "dataset": "nuscenes-mini2", **reference(args.mini2, "v1.0-mini")}
    (REF_DIR / "mini2_reference.json").write_text(json.dumps(out, indent=1) + "\n")

    builder = _load_builder()
    with tempfile.TemporaryDirectory() as tmp:
        info = builder.build(Path(tmp))
        out = {
            **meta,
            "dataset": "synthetic_nuscenes.build()",
            "tables_sha256": info["tables_sha256"],
            **reference(Path(tmp), info["version"]),
        }
    (REF_DIR / "synthetic_reference.json").write_text(json.dumps(out, indent=1) + "\n")
    print("wrote", REF_DIR / "mini2_reference.json", REF_DIR / "synthetic_reference.json")


if __name__ == "__main__":
    main()
