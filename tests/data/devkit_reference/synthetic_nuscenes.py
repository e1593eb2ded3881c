"""A tiny dataset in the raw nuScenes layout, with sweep chains and prev/next annotations.

``nuscenes-mini2`` has single-keyframe scenes and no sweeps, so velocities are NaN and temporal
lag is unavailable there. This builder writes what it lacks, deterministically (no RNG):

- scene ``synth-0001`` (day): keyframes at 0, 0.5, 1.0 and 3.0 s; LiDAR sweeps at 20 Hz and
  camera frames at 12 Hz in between (each camera with its own time offset); a car that
  accelerates (so centred and one-sided velocity differences differ), a pedestrian seen in
  two keyframes, a static barrier, a traffic cone with no points, and debris (not a
  detection class). The 1.0 -> 3.0 s gap exceeds the devkit's 1.5 s one-sided limit.
- scene ``synth-0002`` (night): one keyframe, 4 earlier LiDAR sweeps, no earlier camera frames.

Each LiDAR frame holds a static lattice (fixed in the global frame, so motion-compensated
sweeps must land on it), 3 ego-vehicle returns within 1 m of the sensor, and, in keyframes,
``num_lidar_pts`` points strictly inside each box. Images are 40 x 24 JPEGs whose colour
encodes (camera, frame).

It imports only NumPy and PIL, so the devkit venv can run it too
(``tools/devkit_reference/make_projection_reference.py``): ``build(root)`` returns ``info``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

VERSION = "v1.0-synth"
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
CAM_YAW_DEG = (0.0, -55.0, 55.0, 180.0, 110.0, -110.0)
CAM_OFFSET_S = (-0.035, -0.027, -0.043, 0.010, -0.020, 0.0)
IMG_H, IMG_W = 24, 40
LIDAR_DT = 0.05
CAM_DT = 1.0 / 12.0
T0_US = 1_533_000_000_000_000
EGO_POINTS = np.array([[0.3, 0.2, -1.6], [-0.5, 0.4, -1.6], [0.2, -0.7, -1.7]])

SCENES = (
    {
        "name": "synth-0001",
        "description": "Day, dense traffic, gap in annotations",
        "t0_s": 0.0,
        "origin": (100.0, 200.0, 0.0),
        "keyframes_s": (0.0, 0.5, 1.0, 3.0),
        "lidar_s": (0.0, 3.0),
        "camera_s": (0.0, 3.0),
    },
    {
        "name": "synth-0002",
        "description": "Night, rain",
        "t0_s": 100.0,
        "origin": (500.0, -300.0, 1.0),
        "keyframes_s": (0.0,),
        "lidar_s": (-0.2, 0.0),
        "camera_s": (0.0, 0.0),
    },
)

# name, scene, category, attribute, keyframe indices, points inside, radar points,
# centre(t) offset from the scene origin, size (w, l, h), yaw(t), pitch.
OBJECTS = (
    ("car", 0, "vehicle.car", "vehicle.moving", (0, 1, 2, 3), 9, 3,
     lambda t: (12 + 6 * t + 0.6 * t * t, 6 + 1.5 * t - 0.4 * t * t, 0.9), (1.9, 4.5, 1.6), lambda t: 0.25 + 0.05 * t, 0.015),
    ("pedestrian", 0, "human.pedestrian.adult", "pedestrian.moving", (0, 1), 5, 0,
     lambda t: (8 + 0.8 * t, -4 + 1.1 * t, 0.85), (0.6, 0.7, 1.7), lambda t: 1.2, 0.0),
    ("barrier", 0, "movable_object.barrier", None, (0, 1, 2, 3), 4, 1,
     lambda t: (15.0, -6.0, 0.5), (0.4, 2.5, 1.0), lambda t: 0.3, 0.0),
    ("cone", 0, "movable_object.trafficcone", None, (0, 1), 0, 0,
     lambda t: (30.0, 10.0, 0.4), (0.4, 0.4, 0.8), lambda t: 0.0, 0.0),
    ("debris", 0, "movable_object.debris", None, (0,), 2, 0,
     lambda t: (10.0, -12.0, 0.2), (0.5, 0.5, 0.3), lambda t: 0.7, 0.0),
    ("truck", 1, "vehicle.truck", "vehicle.parked", (0,), 12, 2,
     lambda t: (10.0, 2.0, 1.5), (2.5, 8.0, 3.0), lambda t: -0.4, 0.0),
)  # fmt: skip

CATEGORIES = (
    "human.pedestrian.adult",
    "movable_object.barrier",
    "movable_object.debris",
    "movable_object.trafficcone",
    "vehicle.car",
    "vehicle.truck",
)
ATTRIBUTES = (
    "vehicle.moving",
    "vehicle.stopped",
    "vehicle.parked",
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "pedestrian.moving",
)


def token(*parts) -> str:
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


# ---------------------------------------------------------------- quaternions (w, x, y, z)
def q_axis(axis: str, angle: float) -> np.ndarray:
    q = np.zeros(4)
    # math (libm), not NumPy's SIMD ufuncs: both venvs must write bit-identical tables.
    q[0] = math.cos(angle / 2)
    q["xyz".index(axis) + 1] = math.sin(angle / 2)
    return q


def q_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def q_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) vectors by q, as q v q*."""
    v = np.atleast_2d(v)
    conj = q * np.array([1, -1, -1, -1])
    out = [q_mul(q_mul(q, np.concatenate([[0.0], p])), conj)[1:] for p in v]
    return np.array(out)


def q_ypr(yaw: float, pitch: float, roll: float) -> np.ndarray:
    return q_mul(q_mul(q_axis("z", yaw), q_axis("y", pitch)), q_axis("x", roll))


class Pose:
    """A rigid transform from a quaternion and a translation (local -> parent)."""

    def __init__(self, q, t):
        self.q, self.t = np.asarray(q, dtype=np.float64), np.asarray(t, dtype=np.float64)

    def apply(self, p):
        return q_rotate(self.q, p) + self.t

    def inverse_apply(self, p):
        conj = self.q * np.array([1, -1, -1, -1])
        return q_rotate(conj, np.atleast_2d(p) - self.t)


def ego_pose(scene: dict, t: float) -> Pose:
    o = np.asarray(scene["origin"])
    return Pose(q_ypr(0.3 + 0.2 * t, 0.01, -0.015), o + [8 * t, 3 * t + 0.5 * t * t, 0.02 * t])


LIDAR_CALIB = Pose(q_mul(q_axis("z", -math.pi / 2), q_axis("x", 0.01)), (0.94, 0.0, 1.84))


def camera_calib(i: int) -> tuple[Pose, list[list[float]]]:
    a = math.radians(CAM_YAW_DEG[i])
    # OpenCV camera (x right, y down, z forward) looking along ego heading a.
    q = q_mul(q_axis("z", a - math.pi / 2), q_axis("x", -math.pi / 2))
    pose = Pose(q, (1.2 * math.cos(a) + 0.3, 1.0 * math.sin(a), 1.55))
    f = 20.0 + 1.5 * i
    K = [[f, 0.0, 20.0 + 0.25 * i], [0.0, f, 12.0 - 0.1 * i], [0.0, 0.0, 1.0]]
    return pose, K


def box_points(n: int, centre, wlh, q) -> np.ndarray:
    """n points spread inside a box (within 0.7 of each half-extent), global frame."""
    j = np.arange(n)
    frac = np.stack([(0.5 + j * g) % 1.0 for g in (0.6180339887, 0.7548776662, 0.5698402910)], 1)
    half = np.array([wlh[1], wlh[0], wlh[2]]) / 2  # local x = length, y = width, z = height
    local = (frac * 1.4 - 0.7) * half
    return q_rotate(q, local) + np.asarray(centre) if n else np.zeros((0, 3))


def _inside_any(points: np.ndarray, boxes: list[tuple], margin: float) -> np.ndarray:
    out = np.zeros(len(points), dtype=bool)
    for centre, wlh, q in boxes:
        local = Pose(q, centre).inverse_apply(points)
        half = np.array([wlh[1], wlh[0], wlh[2]]) / 2 + margin
        out |= np.all(np.abs(local) <= half, axis=1)
    return out


def _write_jpg(path: Path, cam: int, frame: int) -> None:
    img = np.zeros((IMG_H, IMG_W, 3), dtype=np.uint8)
    img[..., 0] = (9 * frame + 40 * cam) % 256
    img[..., 1] = (np.arange(IMG_W) * 6)[None, :]
    img[..., 2] = 128
    Image.fromarray(img).save(path, quality=95)


def build(root: Path) -> dict:
    """Write the dataset under ``root`` (``root/v1.0-synth`` + ``samples/`` + ``sweeps/``)."""
    root = Path(root)
    tables: dict[str, list] = {
        name: []
        for name in (
            "attribute",
            "calibrated_sensor",
            "category",
            "ego_pose",
            "instance",
            "log",
            "map",
            "sample",
            "sample_annotation",
            "sample_data",
            "scene",
            "sensor",
            "visibility",
        )
    }
    tables["attribute"] = [{"token": token("attr", a), "name": a, "description": ""} for a in ATTRIBUTES]
    tables["category"] = [
        {"token": token("cat", c), "name": c, "description": "", "index": i} for i, c in enumerate(CATEGORIES)
    ]
    tables["visibility"] = [
        {"token": str(i + 1), "level": lv, "description": ""}
        for i, lv in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"))
    ]
    channels = ("LIDAR_TOP",) + CAMERAS
    for ch in channels:
        tables["sensor"].append(
            {
                "token": token("sensor", ch),
                "channel": ch,
                "modality": "lidar" if ch == "LIDAR_TOP" else "camera",
            }
        )
    calib = {"LIDAR_TOP": (LIDAR_CALIB, [])}
    for i, cam in enumerate(CAMERAS):
        calib[cam] = camera_calib(i)
    for ch, (pose, K) in calib.items():
        tables["calibrated_sensor"].append(
            {
                "token": token("cs", ch),
                "sensor_token": token("sensor", ch),
                "translation": pose.t.tolist(),
                "rotation": pose.q.tolist(),
                "camera_intrinsic": K,
            }
        )
    info: dict = {"version": VERSION, "chains": {}, "lattice_global": {}, "keyframes": {}}

    for si, scene in enumerate(SCENES):
        name = scene["name"]
        log_tok = token("log", name)
        tables["log"].append(
            {
                "token": log_tok,
                "logfile": f"synth-{si}",
                "vehicle": "synth",
                "date_captured": "2018-08-01",
                "location": "nowhere",
            }
        )
        t0 = scene["t0_s"]

        def us(t: float, t0=t0) -> int:
            return T0_US + int(round((t0 + t) * 1e6))

        kf_times = scene["keyframes_s"]
        sample_toks = [token("sample", name, k) for k in range(len(kf_times))]
        info["keyframes"][name] = sample_toks
        for k, tk in enumerate(kf_times):
            tables["sample"].append(
                {
                    "token": sample_toks[k],
                    "timestamp": us(tk),
                    "prev": sample_toks[k - 1] if k > 0 else "",
                    "next": sample_toks[k + 1] if k + 1 < len(kf_times) else "",
                    "scene_token": token("scene", name),
                }
            )
        tables["scene"].append(
            {
                "token": token("scene", name),
                "log_token": log_tok,
                "nbr_samples": len(kf_times),
                "first_sample_token": sample_toks[0],
                "last_sample_token": sample_toks[-1],
                "name": name,
                "description": scene["description"],
            }
        )

        # Objects of this scene: their boxes at each keyframe.
        objs = [o for o in OBJECTS if o[1] == si]
        boxes_at: dict[tuple[str, int], tuple] = {}
        for o in objs:
            oname, _, _, _, kfs, _, _, centre_fn, wlh, yaw_fn, pitch = o
            for k in kfs:
                t = kf_times[k]
                c = np.asarray(scene["origin"]) + np.asarray(centre_fn(t))
                boxes_at[(oname, k)] = (c, wlh, q_ypr(yaw_fn(t), pitch, 0.0))

        # Static lattice, kept 1 m clear of every box at every keyframe.
        gx, gy = np.meshgrid(np.arange(-30.0, 61.0, 5.0), np.arange(-30.0, 31.0, 5.0), indexing="ij")
        lattice = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.3)], 1) + np.asarray(scene["origin"])
        lattice = lattice[~_inside_any(lattice, list(boxes_at.values()), margin=1.0)]
        info["lattice_global"][name] = lattice

        def nearest_sample(t: float, kf_times=kf_times, sample_toks=sample_toks) -> str:
            return sample_toks[int(np.argmin([abs(t - x) for x in kf_times]))]

        chains: dict[str, list[dict]] = {}
        # LiDAR frames at 20 Hz.
        j0, j1 = (int(round(x / LIDAR_DT)) for x in scene["lidar_s"])
        kf_j = {int(round(x / LIDAR_DT)): k for k, x in enumerate(kf_times)}
        frames = []
        for j in range(j0, j1 + 1):
            t = j * LIDAR_DT
            is_kf = j in kf_j
            folder = "samples" if is_kf else "sweeps"
            ts = us(t)
            fname = f"{folder}/LIDAR_TOP/synth-{si}__LIDAR_TOP__{ts}.pcd.bin"
            ego = ego_pose(scene, t)
            pts_global = [lattice]
            if is_kf:
                for o in objs:
                    if (o[0], kf_j[j]) in boxes_at:
                        c, wlh, q = boxes_at[(o[0], kf_j[j])]
                        pts_global.append(box_points(o[5], c, wlh, q))
            pg = np.concatenate(pts_global)
            if is_kf:  # every box must hold exactly the points placed in it
                for o in objs:
                    if (o[0], kf_j[j]) in boxes_at:
                        inside = int(_inside_any(pg, [boxes_at[(o[0], kf_j[j])]], margin=0.0).sum())
                        assert inside == o[5], (
                            f"{o[0]} at keyframe {kf_j[j]} holds {inside} points, not {o[5]}"
                        )
            sensor = LIDAR_CALIB.inverse_apply(ego.inverse_apply(pg))
            sensor = np.concatenate([sensor, EGO_POINTS])
            n = len(sensor)
            cloud = np.zeros((n, 5), dtype=np.float32)
            cloud[:, :3] = sensor
            cloud[:, 3] = j - j0
            cloud[:, 4] = np.arange(n) % 32
            (root / fname).parent.mkdir(parents=True, exist_ok=True)
            cloud.tofile(root / fname)
            frames.append(
                {
                    "token": token("sd", name, "LIDAR_TOP", j),
                    "t": t,
                    "ts": ts,
                    "file": fname,
                    "kf": is_kf,
                    "sample": sample_toks[kf_j[j]] if is_kf else nearest_sample(t),
                    "ego": ego,
                }
            )
        chains["LIDAR_TOP"] = frames
        # Camera frames at 12 Hz, each camera with its own offset.
        k0, k1 = (int(round(x / CAM_DT)) for x in scene["camera_s"])
        kf_k = {int(round(x / CAM_DT)): k for k, x in enumerate(kf_times)}
        for ci, cam in enumerate(CAMERAS):
            frames = []
            for kk in range(k0, k1 + 1):
                t = kk * CAM_DT + CAM_OFFSET_S[ci]
                is_kf = kk in kf_k
                folder = "samples" if is_kf else "sweeps"
                ts = us(t)
                fname = f"{folder}/{cam}/synth-{si}__{cam}__{ts}.jpg"
                (root / fname).parent.mkdir(parents=True, exist_ok=True)
                _write_jpg(root / fname, ci, kk - k0)
                frames.append(
                    {
                        "token": token("sd", name, cam, kk),
                        "t": t,
                        "ts": ts,
                        "file": fname,
                        "kf": is_kf,
                        "sample": sample_toks[kf_k[kk]] if is_kf else nearest_sample(t),
                        "ego": ego_pose(scene, t),
                    }
                )
            chains[cam] = frames
        for ch, frames in chains.items():
            for n_, f in enumerate(frames):
                pose_tok = token("ego", name, ch, f["ts"])
                tables["ego_pose"].append(
                    {
                        "token": pose_tok,
                        "timestamp": f["ts"],
                        "rotation": f["ego"].q.tolist(),
                        "translation": f["ego"].t.tolist(),
                    }
                )
                tables["sample_data"].append(
                    {
                        "token": f["token"],
                        "sample_token": f["sample"],
                        "ego_pose_token": pose_tok,
                        "calibrated_sensor_token": token("cs", ch),
                        "timestamp": f["ts"],
                        "fileformat": "pcd" if ch == "LIDAR_TOP" else "jpg",
                        "is_key_frame": f["kf"],
                        "height": 0 if ch == "LIDAR_TOP" else IMG_H,
                        "width": 0 if ch == "LIDAR_TOP" else IMG_W,
                        "filename": f["file"],
                        "prev": frames[n_ - 1]["token"] if n_ > 0 else "",
                        "next": frames[n_ + 1]["token"] if n_ + 1 < len(frames) else "",
                    }
                )
        info["chains"][name] = {
            ch: [{k: f[k] for k in ("token", "ts", "file", "kf")} for f in frames]
            for ch, frames in chains.items()
        }

        # Instances and annotations.
        for o in objs:
            oname, _, category, attribute, kfs, n_pts, n_radar = o[:7]
            inst_tok = token("instance", name, oname)
            ann_toks = [token("ann", name, oname, k) for k in kfs]
            tables["instance"].append(
                {
                    "token": inst_tok,
                    "category_token": token("cat", category),
                    "nbr_annotations": len(kfs),
                    "first_annotation_token": ann_toks[0],
                    "last_annotation_token": ann_toks[-1],
                }
            )
            for a, k in enumerate(kfs):
                c, wlh, q = boxes_at[(oname, k)]
                tables["sample_annotation"].append(
                    {
                        "token": ann_toks[a],
                        "sample_token": sample_toks[k],
                        "instance_token": inst_tok,
                        "visibility_token": "4",
                        "attribute_tokens": [token("attr", attribute)] if attribute else [],
                        "translation": c.tolist(),
                        "size": list(wlh),
                        "rotation": q.tolist(),
                        "prev": ann_toks[a - 1] if a > 0 else "",
                        "next": ann_toks[a + 1] if a + 1 < len(kfs) else "",
                        "num_lidar_pts": n_pts,
                        "num_radar_pts": n_radar,
                    }
                )
    tables["map"] = [
        {
            "token": token("map"),
            "log_tokens": [r["token"] for r in tables["log"]],
            "category": "semantic_prior",
            "filename": "",
        }
    ]
    table_dir = root / VERSION
    table_dir.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256()
    for name in sorted(tables):
        text = json.dumps(tables[name], indent=1)
        (table_dir / f"{name}.json").write_text(text)
        digest.update(name.encode() + text.encode())
    info["tables_sha256"] = digest.hexdigest()
    info["ego_points_lidar"] = EGO_POINTS
    return info
