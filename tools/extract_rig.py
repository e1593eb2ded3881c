"""Extract the nuScenes sensor rig of scene-0061 into the synthetic world's package data.

Reads the raw nuScenes tables (``<root>/v1.0-mini/{scene,sample,sample_data,calibrated_sensor,
sensor}.json``) and writes ``src/contrastalign/data/synthetic/rig/nuscenes_scene0061.json``:
for LIDAR_TOP and the 6 cameras, the ``calibrated_sensor`` translation (m, ego frame),
rotation quaternion (w, x, y, z, sensor -> ego) and, for cameras, the intrinsics at the
native 1600 x 900 resolution. Only these few numbers are committed; the raw files are not.

    .venv/bin/python tools/extract_rig.py --root ../shared/data/nuscenes-mini2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = REPO_ROOT.parent / "shared" / "data" / "nuscenes-mini2"
DEFAULT_OUT = REPO_ROOT / "src" / "contrastalign" / "data" / "synthetic" / "rig" / "nuscenes_scene0061.json"
CHANNELS = (
    "LIDAR_TOP",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
NATIVE_WIDTH, NATIVE_HEIGHT = 1600, 900


def _table(root: Path, version: str, name: str) -> list[dict]:
    path = root / version / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"nuScenes table {path} not found; pass --root <folder holding {version}/>")
    with path.open() as f:
        return json.load(f)


def extract_rig(root: Path, version: str = "v1.0-mini", scene_name: str = "scene-0061") -> dict:
    """The rig of the first keyframe of ``scene_name`` as a JSON-ready dict."""
    scenes = {s["name"]: s for s in _table(root, version, "scene")}
    if scene_name not in scenes:
        raise KeyError(
            f"scene {scene_name!r} is not in {root / version / 'scene.json'} (has {sorted(scenes)})"
        )
    scene = scenes[scene_name]
    sample_token = scene["first_sample_token"]
    calibrated = {c["token"]: c for c in _table(root, version, "calibrated_sensor")}
    sensors = {s["token"]: s for s in _table(root, version, "sensor")}
    found: dict[str, dict] = {}
    for sd in _table(root, version, "sample_data"):
        if sd["sample_token"] != sample_token or not sd["is_key_frame"]:
            continue
        cs = calibrated[sd["calibrated_sensor_token"]]
        channel = sensors[cs["sensor_token"]]["channel"]
        if channel not in CHANNELS:
            continue
        entry = {
            "channel": channel,
            "translation": [float(v) for v in cs["translation"]],
            "rotation": [float(v) for v in cs["rotation"]],
            "calibrated_sensor_token": cs["token"],
        }
        if channel.startswith("CAM"):
            if (sd["width"], sd["height"]) != (NATIVE_WIDTH, NATIVE_HEIGHT):
                raise ValueError(f"{channel} image is {sd['width']}x{sd['height']}, expected 1600x900")
            entry["camera_intrinsic"] = [[float(v) for v in row] for row in cs["camera_intrinsic"]]
        found[channel] = entry
    missing = [c for c in CHANNELS if c not in found]
    if missing:
        raise ValueError(f"sample {sample_token} of {scene_name} has no keyframe sample_data for {missing}")
    return {
        "source": f"nuScenes {version} {scene_name}, sample {sample_token}, calibrated_sensor table",
        "license": "nuScenes (c) Motional, CC BY-NC-SA 4.0",
        "frames": "translation in metres and rotation quaternion (w, x, y, z) map the sensor frame to the ego frame",
        "native_image_size": {"width": NATIVE_WIDTH, "height": NATIVE_HEIGHT},
        "sensors": [found[c] for c in CHANNELS],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="nuScenes root (holds v1.0-mini/)")
    p.add_argument("--version", default="v1.0-mini")
    p.add_argument("--scene", default="scene-0061")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args(argv)
    rig = extract_rig(args.root, args.version, args.scene)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rig, indent=2) + "\n")
    print(f"wrote {args.out} ({len(rig['sensors'])} sensors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
