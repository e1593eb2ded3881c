"""nuScenes in its raw layout (v1.0 JSON tables + ``samples/``, optionally ``sweeps/``), read
without nuscenes-devkit.

Every keyframe becomes a ``Sample`` in the LiDAR (LIDAR_TOP) frame of that keyframe:

- ``points`` (N, 5) float32 ``(x, y, z, intensity, ring)`` from the ``.pcd.bin``; with
  ``num_sweeps > 0`` the previous LiDAR sweeps are moved into the keyframe's LiDAR frame
  through each sweep's own ego pose (BEVFusion / mmdet3d ``LoadPointsFromMultiSweeps``).
  Rows with NaN or inf values are dropped, with a ``NonFinitePointsWarning`` that counts them.
- ``images`` (6, 900, 1600, 3) uint8 RGB at native size, ``classes.CAMERAS`` order.
- ``cam2lidar[c] = inv(lidar2ego) @ inv(ego2global_lidar) @ ego2global_cam[c] @ cam2ego[c]``:
  each camera is taken at its own timestamp, with its own ego pose.
- ``boxes`` converted from the global frame with ``geometry.boxes.nusc_to_lidar``; velocity
  from the prev/next annotations of the same instance, as the devkit's ``box_velocity``.
- ``ego_times`` / ``ego_poses``: the ego_pose records of the LIDAR_TOP keyframe and of its
  ``prev`` chain back ``max_lag_s`` seconds, plus those of the 6 keyframe cameras, sorted by
  time, one per timestamp (``data/ego_motion.py`` turns them into the LiDAR frame's motion).

Frames: ``T_a2b`` maps frame-a points to frame b (``geometry/transforms.py``). The tables are
loaded once and indexed by token, so walking a sensor's ``prev`` chain (for sweeps and for
temporal lag) is a dictionary lookup per step.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from contrastalign.classes import ATTRIBUTE_TO_ID, CAMERAS, CATEGORY_TO_CLASS, CLASS_TO_ID, NO_ATTRIBUTE
from contrastalign.data.sample import POINT_DIM, Sample
from contrastalign.data.source import Modality, TemporalLagUnavailable
from contrastalign.geometry.boxes import nusc_to_lidar
from contrastalign.geometry.transforms import make_transform, quat_to_matrix

__all__ = [
    "NuScenesSource",
    "NuScenesAnnotation",
    "NuScenesFormatError",
    "NuScenesMissingError",
    "MissingImageWarning",
    "NonFinitePointsWarning",
    "TABLES",
    "load_points",
    "official_split_scenes",
]

LIDAR_CHANNEL = "LIDAR_TOP"
_POINT_BYTES = POINT_DIM * 4  # float32 x 5

TABLES: tuple[str, ...] = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)

# The fields this reader uses, per table; every record is checked for them once, at load.
_REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    "attribute": ("token", "name"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "category": ("token", "name"),
    "ego_pose": ("token", "timestamp", "translation", "rotation"),
    "instance": ("token", "category_token"),
    "log": ("token",),
    "sample": ("token", "timestamp", "scene_token"),
    "sample_annotation": (
        "token",
        "sample_token",
        "instance_token",
        "attribute_tokens",
        "translation",
        "size",
        "rotation",
        "prev",
        "next",
        "num_lidar_pts",
        "num_radar_pts",
    ),
    "sample_data": (
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "timestamp",
        "is_key_frame",
        "filename",
        "prev",
        "next",
    ),
    "scene": ("token", "log_token", "name", "description"),
    "sensor": ("token", "channel", "modality"),
    "visibility": ("token",),
}

_SPLITS_FILE = "nuscenes_splits.json"
# The splits ``NuScenesSource.from_config`` takes; the last three name the version they belong to.
SPLITS = ("train", "val", "all", "test", "mini_train", "mini_val")
OFFICIAL_ONLY_SPLITS = {"test": "v1.0-test", "mini_train": "v1.0-mini", "mini_val": "v1.0-mini"}


class NuScenesMissingError(FileNotFoundError):
    """A file or folder of the dataset is missing; the message names the path and what to do."""


class NuScenesFormatError(ValueError):
    """A table, record or sensor file is malformed; the message names the file/table and field."""


class MissingImageWarning(UserWarning):
    """An unreadable camera image was zero-filled (``zero_fill_missing_images=True``)."""


class NonFinitePointsWarning(UserWarning):
    """LiDAR points with NaN or inf values were dropped; the message names the file and the count."""


@dataclass(frozen=True)
class NuScenesAnnotation:
    """One ``sample_annotation`` of a keyframe, every category included.

    Attributes:
        token: the sample_annotation token.
        instance_token: its instance.
        category: the nuScenes category name, e.g. ``vehicle.car``.
        detection_class: the detection class (``classes.CLASSES``) or None if not one.
        attribute: the attribute name, or None when ``attribute_tokens`` is empty.
        box: (9,) ``(x, y, z, l, w, h, yaw, vx, vy)`` in the keyframe's LiDAR frame.
        velocity_global: (3,) global-frame velocity in m/s, NaN when it cannot be estimated.
        num_lidar_pts, num_radar_pts: from the table.
    """

    token: str
    instance_token: str
    category: str
    detection_class: str | None
    attribute: str | None
    box: np.ndarray
    velocity_global: np.ndarray
    num_lidar_pts: int
    num_radar_pts: int


def official_split_scenes() -> dict[str, list[str]]:
    """The devkit's official scene lists (``train``, ``val``, ``test``, ``mini_train``,
    ``mini_val``), stored in ``data/nuscenes_splits.json`` (see its ``source`` field)."""
    try:
        text = resources.files("contrastalign.data").joinpath(_SPLITS_FILE).read_text()
    except FileNotFoundError as e:
        raise NuScenesMissingError(
            f"contrastalign/data/{_SPLITS_FILE} is missing from the installed package; reinstall "
            "contrastalign, or set data.train_scenes and data.val_scenes explicitly"
        ) from e
    data = json.loads(text)
    return {k: list(v) for k, v in data["splits"].items()}


def load_points(path: str | os.PathLike, non_finite: str = "raise") -> np.ndarray:
    """Read a nuScenes ``.pcd.bin``: (N, 5) float32 ``(x, y, z, intensity, ring)``, sensor frame.

    ``non_finite``: what to do with rows holding NaN or inf: ``"raise"`` (``NuScenesFormatError``)
    or ``"drop"`` them with a ``NonFinitePointsWarning`` that names the file and counts them
    (what ``NuScenesSource`` does: a few bad returns should not stop a run).
    """
    if non_finite not in ("raise", "drop"):
        raise ValueError(f"non_finite must be 'raise' or 'drop', got {non_finite!r}")
    path = Path(path)
    if not path.is_file():
        raise NuScenesMissingError(
            f"LiDAR file {path} does not exist; check data.root, and download the nuScenes "
            "'samples' (and 'sweeps' for num_sweeps > 0 or temporal lag) blobs for this version"
        )
    size = path.stat().st_size
    if size == 0 or size % _POINT_BYTES:
        raise NuScenesFormatError(
            f"LiDAR file {path} has {size} bytes, which is not a positive multiple of "
            f"{_POINT_BYTES} (float32 x {POINT_DIM} per point): it is truncated or not a "
            "nuScenes .pcd.bin; download it again"
        )
    points = np.fromfile(path, dtype=np.float32).reshape(-1, POINT_DIM)
    finite = np.isfinite(points).all(1)
    if not finite.all():
        bad = int((~finite).sum())
        if non_finite == "raise":
            raise NuScenesFormatError(f"LiDAR file {path} has {bad} non-finite points; download it again")
        warnings.warn(
            f"LiDAR file {path}: dropped {bad} of {len(points)} points with NaN or inf values",
            NonFinitePointsWarning,
            stacklevel=2,
        )
        points = points[finite]
    return points


def _read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB, read-only. ``tobytes`` + ``frombuffer`` is about twice as fast as
    ``np.asarray(image)`` on a 1600 x 900 JPEG (see benchmarks/nuscenes_loading.py)."""
    with Image.open(path) as im:
        im.load()
        rgb = im if im.mode == "RGB" else im.convert("RGB")
        return np.frombuffer(rgb.tobytes(), dtype=np.uint8).reshape(rgb.height, rgb.width, 3)


def _rigid(record: dict, table: str) -> np.ndarray:
    """(4, 4) float64 transform of a calibrated_sensor (sensor -> ego) or ego_pose (ego -> global)."""
    t = np.asarray(record["translation"], dtype=np.float64)
    q = np.asarray(record["rotation"], dtype=np.float64)
    if t.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise NuScenesFormatError(
            f"{table} record {record['token']!r}: 'translation' must be 3 finite numbers and "
            f"'rotation' a quaternion of 4 (w, x, y, z); got {record['translation']!r}, {record['rotation']!r}"
        )
    if np.linalg.norm(q) < 1e-9:
        raise NuScenesFormatError(
            f"{table} record {record['token']!r}: 'rotation' is the zero quaternion; fix the table"
        )
    return make_transform(quat_to_matrix(q), t)


def _versions(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / "sample.json").is_file())


def resolve_version(root: str | Path, version: str) -> str:
    """``version``, or for ``"auto"`` the only version folder under ``root`` (clear error otherwise)."""
    if version != "auto":
        return version
    root = Path(root).expanduser()
    found = _versions(root) if root.is_dir() else []
    if len(found) != 1:
        raise NuScenesMissingError(
            f"data.version=auto needs exactly one version folder under {root}, found "
            f"{found or 'none'}; set data.version to one of them"
        )
    return found[0]


class _Tables:
    """The v1.0 JSON tables of one version, loaded once and indexed by token."""

    def __init__(self, root: Path, version: str):
        if not root.is_dir():
            raise NuScenesMissingError(
                f"nuScenes root {root} does not exist or is not a folder; set data.root to the "
                "folder that holds the version folder (e.g. v1.0-trainval/) and samples/"
            )
        found = _versions(root)
        version = resolve_version(root, version)
        table_dir = root / version
        self.version = version
        if not table_dir.is_dir():
            raise NuScenesMissingError(
                f"version folder {table_dir} does not exist; versions found under {root}: "
                f"{found or 'none'}; set data.version to one of them"
            )
        self.dir = table_dir
        self.records: dict[str, list[dict]] = {}
        self.index: dict[str, dict[str, dict]] = {}
        for name in TABLES:
            rows = self._load(table_dir / f"{name}.json", name)
            self.records[name] = rows
            self.index[name] = {r["token"]: r for r in rows}

    @staticmethod
    def _load(path: Path, name: str) -> list[dict]:
        if not path.is_file():
            raise NuScenesMissingError(
                f"table {path} is missing; a nuScenes version folder needs {', '.join(t + '.json' for t in TABLES)}"
            )
        try:
            with open(path, encoding="utf-8") as f:
                rows = json.load(f)
        except json.JSONDecodeError as e:
            raise NuScenesFormatError(f"table {path} is not valid JSON ({e}); download it again") from e
        if not isinstance(rows, list):
            raise NuScenesFormatError(
                f"table {path} must hold a JSON list of records, got {type(rows).__name__}"
            )
        required = frozenset(_REQUIRED_FIELDS[name])
        for i, r in enumerate(rows):
            if not isinstance(r, dict) or not required <= r.keys():
                have = sorted(r) if isinstance(r, dict) else type(r).__name__
                missing = sorted(required - set(r)) if isinstance(r, dict) else sorted(required)
                raise NuScenesFormatError(
                    f"table {path}: record {i} lacks field(s) {missing} (it has {have}); "
                    f"every {name} record needs {sorted(required)}"
                )
        return rows

    def get(self, table: str, token: str, referrer: str = "") -> dict:
        try:
            return self.index[table][token]
        except KeyError:
            by = f" (referenced by {referrer})" if referrer else ""
            raise NuScenesFormatError(
                f"table {self.dir / (table + '.json')} has no record with token {token!r}{by}; "
                "the tables are inconsistent: use the tables of one nuScenes version"
            ) from None


class NuScenesSource:
    """The keyframes of a nuScenes version (or of some of its scenes), as ``Sample`` objects.

    Implements ``data.source.SampleSource``. Keyframes are ordered by the ``scene`` table and,
    within a scene, by timestamp.

    Args:
        root: dataset folder, holding ``<version>/`` (the tables), ``samples/`` and optionally
            ``sweeps/``.
        version: the version folder, e.g. ``v1.0-trainval`` or ``v1.0-mini``.
        split: a label for this source (``SampleSource.split``); it selects nothing by itself
            (use ``scenes``, or ``from_config`` which maps train/val to scene lists).
        scenes: scene names to keep (None = every scene of the version).
        num_sweeps: previous LiDAR sweeps accumulated into each keyframe (BEVFusion: 9).
        zero_fill_missing_images: zero-fill an unreadable image (flagged in ``image_valid``,
            with a ``MissingImageWarning``) instead of raising.
        sweep_remove_close_m: sweep points with |x| and |y| both below this (sweep sensor
            frame) are the ego vehicle's own returns and are dropped (mmdet3d: 1.0 m).
        velocity_max_time_diff_s: the devkit's ``box_velocity(max_time_diff=1.5)``.
        lag_tolerance_s: ``lagged`` needs a frame within this of ``t - lag_s``.
        max_lag_s: how far back (s) the ego poses a ``Sample`` carries reach along the
            LIDAR_TOP ``prev`` chain (``Sample.ego_times``; 20 Hz with sweeps).
        missing_scenes: ``"error"`` if a name in ``scenes`` is not in the scene table,
            ``"ignore"`` to keep those present (an official split over a partial download);
            none present is always an error.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        version: str,
        split: str = "all",
        scenes: Sequence[str] | None = None,
        num_sweeps: int = 0,
        zero_fill_missing_images: bool = False,
        *,
        sweep_remove_close_m: float = 1.0,
        velocity_max_time_diff_s: float = 1.5,
        lag_tolerance_s: float = 0.05,
        missing_scenes: str = "error",
        max_lag_s: float = 1.0,
    ):
        if int(num_sweeps) < 0:
            raise ValueError(f"num_sweeps must be >= 0, got {num_sweeps}")
        if lag_tolerance_s < 0 or velocity_max_time_diff_s <= 0 or sweep_remove_close_m < 0:
            raise ValueError(
                "lag_tolerance_s and sweep_remove_close_m must be >= 0 and velocity_max_time_diff_s > 0, "
                f"got {lag_tolerance_s}, {sweep_remove_close_m}, {velocity_max_time_diff_s}"
            )
        self.root = Path(root).expanduser()
        self.version = str(version)
        self.split = str(split)
        self.num_sweeps = int(num_sweeps)
        self.zero_fill_missing_images = bool(zero_fill_missing_images)
        self.sweep_remove_close_m = float(sweep_remove_close_m)
        self.velocity_max_time_diff_s = float(velocity_max_time_diff_s)
        self.lag_tolerance_s = float(lag_tolerance_s)
        if not (np.isfinite(max_lag_s) and max_lag_s >= 0):
            raise ValueError(f"max_lag_s must be a finite number >= 0, got {max_lag_s}")
        self.max_lag_s = float(max_lag_s)
        if missing_scenes not in ("error", "ignore"):
            raise ValueError(f"missing_scenes must be 'error' or 'ignore', got {missing_scenes!r}")
        self._t = _Tables(self.root, self.version)
        self.version = self._t.version  # "auto" resolved to the folder found
        self._index_tables()
        self._select_scenes(scenes, missing_scenes)
        self._warned_short_sweeps = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: Any, split: str) -> NuScenesSource:
        """Build from a ``NuScenesDataConfig`` node (``cfg.data``).

        ``split`` ``"train"``/``"val"`` selects ``cfg.train_scenes``/``cfg.val_scenes``; when
        that is null, v1.0-trainval uses the devkit's official split and any other version
        uses every scene. ``"all"`` keeps every scene. ``"test"`` is the official test split
        of v1.0-test (no annotations: its samples have no boxes, so only predictions can be
        made), and ``"mini_train"``/``"mini_val"`` the devkit's lists for v1.0-mini; scenes of
        those lists that a download lacks are skipped.
        """
        if split not in SPLITS:
            raise ValueError(f"nuScenes split must be one of {list(SPLITS)}, got {split!r}")
        scenes, missing = None, "error"
        if split in OFFICIAL_ONLY_SPLITS:
            version = resolve_version(cfg.root, str(cfg.version))
            want = OFFICIAL_ONLY_SPLITS[split]
            if version != want:
                raise ValueError(
                    f"split={split} is an official split of {want}, but data.version is {version}; "
                    f"set data.version={want}"
                    + (" (the test tables hold no annotations)" if split == "test" else "")
                )
            scenes, missing = official_split_scenes()[split], "ignore"
        elif split != "all":
            listed = cfg.train_scenes if split == "train" else cfg.val_scenes
            if listed is not None:
                scenes = [str(s) for s in listed]
            elif (
                Path(str(cfg.root)).expanduser().is_dir()
                and resolve_version(cfg.root, str(cfg.version)) == "v1.0-trainval"
            ):
                scenes, missing = official_split_scenes()[split], "ignore"
        return cls(
            root=str(cfg.root),
            version=str(cfg.version),
            split=split,
            scenes=scenes,
            num_sweeps=int(cfg.num_sweeps),
            zero_fill_missing_images=bool(cfg.zero_fill_missing_images),
            sweep_remove_close_m=float(cfg.sweep_remove_close_m),
            velocity_max_time_diff_s=float(cfg.velocity_max_time_diff_s),
            lag_tolerance_s=float(cfg.lag_tolerance_s),
            missing_scenes=missing,
        )

    def _index_tables(self) -> None:
        t = self._t
        self._channel_of_cs: dict[str, str] = {}
        for cs in t.records["calibrated_sensor"]:
            sensor = t.get("sensor", cs["sensor_token"], f"calibrated_sensor {cs['token']!r}")
            self._channel_of_cs[cs["token"]] = sensor["channel"]
        # (sample token, channel) -> keyframe sample_data token.
        self._keyframe_sd: dict[tuple[str, str], str] = {}
        for sd in t.records["sample_data"]:
            if not sd["is_key_frame"]:
                continue
            channel = self._channel_of_cs.get(sd["calibrated_sensor_token"])
            if channel is None:
                t.get("calibrated_sensor", sd["calibrated_sensor_token"], f"sample_data {sd['token']!r}")
            self._keyframe_sd[(sd["sample_token"], channel)] = sd["token"]
        self._anns_of_sample: dict[str, list[str]] = {}
        for ann in t.records["sample_annotation"]:
            self._anns_of_sample.setdefault(ann["sample_token"], []).append(ann["token"])
        self._instance_id = {r["token"]: i for i, r in enumerate(t.records["instance"])}
        self._samples_of_scene: dict[str, list[dict]] = {}
        for s in t.records["sample"]:
            self._samples_of_scene.setdefault(s["scene_token"], []).append(s)
        for rows in self._samples_of_scene.values():
            rows.sort(key=lambda r: r["timestamp"])

    def _select_scenes(self, scenes: Sequence[str] | None, missing_scenes: str) -> None:
        t = self._t
        by_name = {sc["name"]: sc for sc in t.records["scene"]}
        if scenes is None:
            chosen = t.records["scene"]
        else:
            wanted = [str(s) for s in scenes]
            unknown = [s for s in wanted if s not in by_name]
            if unknown and len(unknown) == len(wanted):
                raise ValueError(
                    f"none of the {len(wanted)} requested scenes is in {t.dir / 'scene.json'} "
                    f"(e.g. {unknown[:5]}); it has {sorted(by_name)[:10]}{' ...' if len(by_name) > 10 else ''}. "
                    "Check data.train_scenes / data.val_scenes and data.version"
                )
            if unknown and missing_scenes == "error":
                raise ValueError(
                    f"scenes {unknown[:10]} are not in {t.dir / 'scene.json'}; "
                    "check data.train_scenes / data.val_scenes and data.version"
                )
            keep = set(wanted)
            chosen = [sc for sc in t.records["scene"] if sc["name"] in keep]
        self._samples: list[dict] = []
        for sc in chosen:
            t.get("log", sc["log_token"], f"scene {sc['name']!r}")
            self._samples.extend(self._samples_of_scene.get(sc["token"], []))
        self._scene_of_sample = {
            s["token"]: t.get("scene", s["scene_token"], f"sample {s['token']!r}") for s in self._samples
        }

    # ------------------------------------------------------------------ SampleSource
    def __len__(self) -> int:
        return len(self._samples)

    def __getitem__(self, index: int) -> Sample:
        s = self._sample(index)
        lidar_sd = self._keyframe(s, LIDAR_CHANNEL)
        lidar2ego, ego2global = self._sd_transforms(lidar_sd)
        points = self._lidar_points(lidar_sd, lidar2ego, ego2global)
        cam_sds = [self._keyframe(s, c) for c in CAMERAS]
        images, valid = self._images(cam_sds, s)
        return self._build(s, lidar_sd, lidar2ego, ego2global, points, cam_sds, images, valid)

    def lagged(self, index: int, lag_s: float, modality: Modality) -> Sample:
        """Keyframe ``index`` with ``modality`` as captured ``lag_s`` seconds earlier.

        Each sensor's frame is the one of its ``prev`` chain (sweeps and earlier keyframes)
        closest to its own keyframe timestamp minus ``lag_s`` (ties: the more recent). Boxes,
        calibration and timestamps stay the keyframe's: the model is told nothing. Lagged
        LiDAR points stay in the older sweep's own sensor frame (no ego-motion compensation);
        its own ``num_sweeps`` previous sweeps are accumulated into that frame.

        Raises ``TemporalLagUnavailable`` if a sensor has no frame within
        ``lag_tolerance_s`` of the target time. A lagged camera's ``counterparts`` are NaN
        (unknown: camera sweeps carry no annotations), and its ``true_cam_lag_s`` records the
        truth (``true_camera_lag_s``). The ego poses stay the keyframe's: those of the
        cameras at the times ``cam_timestamps`` states, so they do not reveal the lag.
        """
        chosen = self.lagged_sample_data(index, lag_s, modality)
        s = self._sample(index)
        lidar_sd = self._keyframe(s, LIDAR_CHANNEL)
        lidar2ego, ego2global = self._sd_transforms(lidar_sd)
        cam_sds = [self._keyframe(s, c) for c in CAMERAS]
        if modality == "lidar":
            old = self._t.get("sample_data", chosen[LIDAR_CHANNEL])
            old_l2e, old_e2g = self._sd_transforms(old)
            points = self._lidar_points(old, old_l2e, old_e2g)
            images, valid = self._images(cam_sds, s)
        else:
            points = self._lidar_points(lidar_sd, lidar2ego, ego2global)
            images, valid = self._images([self._t.get("sample_data", chosen[c]) for c in CAMERAS], s)
        true_lag = None
        if modality == "camera":
            true_lag = self._camera_lag_s(cam_sds, [self._t.get("sample_data", chosen[c]) for c in CAMERAS])
        out = self._build(
            s, lidar_sd, lidar2ego, ego2global, points, cam_sds, images, valid, true_cam_lag_s=true_lag
        )
        if modality == "camera" and lag_s > 0:
            # Camera sweeps are not annotated: where each object stood when the lagged images
            # were taken is unknown (NaN counterparts; diagnostics and losses skip them).
            out = out.replace(counterparts=np.full((len(out.boxes), 3), np.nan))
        return out

    def lagged_sample_data(self, index: int, lag_s: float, modality: Modality) -> dict[str, str]:
        """The sample_data token that ``lagged`` uses for each sensor of ``modality``
        (``{channel: token}``; one entry for ``lidar``, six for ``camera``)."""
        if modality not in ("camera", "lidar"):
            raise ValueError(f"modality must be 'camera' or 'lidar', got {modality!r}")
        if not (lag_s >= 0 and np.isfinite(lag_s)):
            raise ValueError(f"lag_s must be a finite number >= 0, got {lag_s}")
        s = self._sample(index)
        channels = (LIDAR_CHANNEL,) if modality == "lidar" else CAMERAS
        return {c: self._closest_earlier(self._keyframe(s, c), lag_s, s) for c in channels}

    def true_camera_lag_s(self, index: int, lag_s: float) -> np.ndarray:
        """(6,) float64 ``lagged(index, lag_s, "camera").true_cam_lag_s`` without loading any
        image: per camera, its keyframe timestamp minus that of the frame ``lagged`` picks, in
        seconds (>= 0; the chosen frame is never later than the keyframe)."""
        chosen = self.lagged_sample_data(index, lag_s, "camera")
        s = self._sample(index)
        key = [self._keyframe(s, c) for c in CAMERAS]
        return self._camera_lag_s(key, [self._t.get("sample_data", chosen[c]) for c in CAMERAS])

    @staticmethod
    def _camera_lag_s(key_sds: list[dict], used_sds: list[dict]) -> np.ndarray:
        """(6,) keyframe camera timestamps minus the timestamps of the frames used, in s."""
        key = np.array([sd["timestamp"] for sd in key_sds], dtype=np.int64)
        used = np.array([sd["timestamp"] for sd in used_sds], dtype=np.int64)
        return (key - used) / 1e6

    # ------------------------------------------------------------------ annotations
    def annotations(self, index: int) -> list[NuScenesAnnotation]:
        """Every annotation of keyframe ``index`` (all categories), in table order."""
        s = self._sample(index)
        lidar_sd = self._keyframe(s, LIDAR_CHANNEL)
        lidar2ego, ego2global = self._sd_transforms(lidar_sd)
        return self._annotations(s, ego2global @ lidar2ego)

    @property
    def has_annotations(self) -> bool:
        """False for a version without annotations (v1.0-test): nothing can be evaluated there."""
        return len(self._t.records["sample_annotation"]) > 0

    def ground_truth(self, index: int) -> dict[str, np.ndarray]:
        """Keyframe ``index``'s detection ground truth in the **global** frame, read from the
        tables alone (no sensor file), as the devkit's ``load_gt`` and ``filter_eval_boxes`` see it:

        - ``boxes`` (M, 9) ``(x, y, z, l, w, h, yaw, vx, vy)``: the annotation's centre, its size
          ``(w, l, h)`` reordered, the yaw of its rotated x axis (``quaternion_yaw``) and
          ``box_velocity``'s xy (NaN without neighbours);
        - ``labels`` (M,), ``attributes`` (M,) (-1 = none), ``num_pts`` (M,) LiDAR + radar points;
        - ``ego_xy`` (2,): the LIDAR_TOP ego pose's xy (``add_center_dist``);
        - ``bike_racks`` (R, 7): ``static_object.bicycle_rack`` annotations as yaw-only boxes.

        The keys are ``evaluation.metrics.SampleGroundTruth``'s fields."""
        s = self._sample(index)
        t = self._t
        lidar_sd = self._keyframe(s, LIDAR_CHANNEL)
        pose = t.get("ego_pose", lidar_sd["ego_pose_token"], f"sample_data {lidar_sd['token']!r}")
        boxes, labels, attrs, pts, racks = [], [], [], [], []
        for token in self._anns_of_sample.get(s["token"], []):
            ann = t.get("sample_annotation", token)
            ref = f"sample_annotation {token!r}"
            inst = t.get("instance", ann["instance_token"], ref)
            category = t.get("category", inst["category_token"], f"instance {inst['token']!r}")["name"]
            w, l, h = (float(v) for v in ann["size"])
            R = quat_to_matrix(np.asarray(ann["rotation"], dtype=np.float64))
            yaw = float(np.arctan2(R[1, 0], R[0, 0]))
            x, y, z = (float(v) for v in ann["translation"])
            if category == "static_object.bicycle_rack":
                racks.append([x, y, z, l, w, h, yaw])
            cname = CATEGORY_TO_CLASS.get(category)
            if cname is None:
                continue
            if len(ann["attribute_tokens"]) > 1:
                raise NuScenesFormatError(
                    f"{ref} has {len(ann['attribute_tokens'])} attribute_tokens; nuScenes detection allows at most one"
                )
            vel = self.box_velocity(token)
            boxes.append([x, y, z, l, w, h, yaw, vel[0], vel[1]])
            labels.append(CLASS_TO_ID[cname])
            names = [t.get("attribute", a, ref)["name"] for a in ann["attribute_tokens"]]
            attrs.append(ATTRIBUTE_TO_ID[names[0]] if names else NO_ATTRIBUTE)
            pts.append(int(ann["num_lidar_pts"]) + int(ann["num_radar_pts"]))
        return {
            "boxes": np.array(boxes, dtype=np.float64).reshape(-1, 9),
            "labels": np.array(labels, dtype=np.int64),
            "attributes": np.array(attrs, dtype=np.int64),
            "num_pts": np.array(pts, dtype=np.int64),
            "ego_xy": np.asarray(pose["translation"], dtype=np.float64)[:2],
            "bike_racks": np.array(racks, dtype=np.float64).reshape(-1, 7),
        }

    def night(self, index: int) -> bool:
        """Whether keyframe ``index``'s scene description says night (``Sample.night``)."""
        scene = self._scene_of_sample[self._sample(index)["token"]]
        return "night" in str(scene["description"]).lower()

    def box_velocity(self, annotation_token: str) -> np.ndarray:
        """(3,) global velocity (m/s) of an annotation, as nuscenes-devkit's ``box_velocity``.

        Centred difference between the prev and next annotation of the instance when both
        exist (allowed up to 2 x ``velocity_max_time_diff_s`` apart), else the one-sided
        difference with the current one (up to ``velocity_max_time_diff_s``); NaN when the
        instance has a single annotation or the frames are too far apart. Times are those
        of the annotations' samples.
        """
        t = self._t
        cur = t.get("sample_annotation", annotation_token)
        has_prev, has_next = cur["prev"] != "", cur["next"] != ""
        if not (has_prev or has_next):
            return np.full(3, np.nan)
        ref = f"sample_annotation {cur['token']!r}"
        first = t.get("sample_annotation", cur["prev"], ref) if has_prev else cur
        last = t.get("sample_annotation", cur["next"], ref) if has_next else cur
        t_first = 1e-6 * t.get("sample", first["sample_token"], ref)["timestamp"]
        t_last = 1e-6 * t.get("sample", last["sample_token"], ref)["timestamp"]
        dt = t_last - t_first
        max_dt = self.velocity_max_time_diff_s * (2.0 if has_prev and has_next else 1.0)
        if dt > max_dt:
            return np.full(3, np.nan)
        if dt <= 0:
            raise NuScenesFormatError(
                f"annotations {first['token']!r} -> {last['token']!r} of instance {cur['instance_token']!r} "
                f"are not in time order (dt = {dt:.6f} s); check the prev/next links of sample_annotation"
            )
        return (np.asarray(last["translation"], dtype=np.float64) - np.asarray(first["translation"])) / dt

    def sensor_files(self, index: int) -> dict[str, Path]:
        """Paths of keyframe ``index``'s sensor files: ``{"LIDAR_TOP": ..., "CAM_FRONT": ...}``."""
        s = self._sample(index)
        return {c: self.root / self._keyframe(s, c)["filename"] for c in (LIDAR_CHANNEL, *CAMERAS)}

    @property
    def sample_tokens(self) -> list[str]:
        """Sample tokens, in index order."""
        return [s["token"] for s in self._samples]

    # ------------------------------------------------------------------ internals
    def _sample(self, index: int) -> dict:
        n = len(self._samples)
        i = int(index)
        if not -n <= i < n:
            raise IndexError(f"keyframe index {index} out of range for {n} keyframes")
        return self._samples[i]

    def _keyframe(self, s: dict, channel: str) -> dict:
        token = self._keyframe_sd.get((s["token"], channel))
        if token is None:
            raise NuScenesFormatError(
                f"sample {s['token']!r} (scene {self._scene_of_sample[s['token']]['name']!r}) has no "
                f"keyframe sample_data for {channel} in {self._t.dir / 'sample_data.json'}; "
                "every keyframe needs LIDAR_TOP and the 6 cameras"
            )
        return self._t.get("sample_data", token)

    def _sd_transforms(self, sd: dict) -> tuple[np.ndarray, np.ndarray]:
        """(sensor2ego, ego2global) of a sample_data, each (4, 4) float64."""
        ref = f"sample_data {sd['token']!r}"
        cs = self._t.get("calibrated_sensor", sd["calibrated_sensor_token"], ref)
        pose = self._t.get("ego_pose", sd["ego_pose_token"], ref)
        return _rigid(cs, "calibrated_sensor"), _rigid(pose, "ego_pose")

    def _lidar_points(self, sd: dict, lidar2ego: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
        """(N, 5) points of a LiDAR sample_data plus its ``num_sweeps`` previous sweeps, all in
        that sample_data's sensor frame."""
        points = [load_points(self.root / sd["filename"], non_finite="drop")]
        if self.num_sweeps:
            global2lidar = np.linalg.inv(ego2global @ lidar2ego)
            cur, found = sd, 0
            while found < self.num_sweeps and cur["prev"]:
                cur = self._t.get("sample_data", cur["prev"], f"sample_data {cur['token']!r} (prev)")
                sw = load_points(self.root / cur["filename"], non_finite="drop")
                r = self.sweep_remove_close_m
                sw = sw[~((np.abs(sw[:, 0]) < r) & (np.abs(sw[:, 1]) < r))]
                s2e, e2g = self._sd_transforms(cur)
                T = global2lidar @ e2g @ s2e
                moved = sw.copy()
                moved[:, :3] = (sw[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
                points.append(moved)
                found += 1
            if found < self.num_sweeps and not self._warned_short_sweeps:
                self._warned_short_sweeps = True
                warnings.warn(
                    f"num_sweeps={self.num_sweeps} but LiDAR sample_data {sd['token']!r} has only {found} "
                    "previous sweeps (the start of a scene, or a dataset without sweeps); using those",
                    stacklevel=3,
                )
        return np.concatenate(points) if len(points) > 1 else points[0]

    def _images(self, cam_sds: list[dict], s: dict) -> tuple[np.ndarray, np.ndarray]:
        """(6, H, W, 3) uint8 images and (6,) validity of the given camera sample_data."""
        loaded: list[np.ndarray | None] = []
        errors: list[str] = []
        for c, sd in zip(CAMERAS, cam_sds):
            path = self.root / sd["filename"]
            try:
                loaded.append(_read_rgb(path))
            except (OSError, ValueError, Image.DecompressionBombError) as e:
                missing = isinstance(e, FileNotFoundError)
                what = "does not exist" if missing else f"cannot be read as an image ({e})"
                msg = f"{c} image {path} {what}"
                if not self.zero_fill_missing_images:
                    hint = (
                        "; check data.root and download the nuScenes samples/sweeps blobs, or set "
                        "data.zero_fill_missing_images=true to zero-fill it"
                    )
                    err = NuScenesMissingError if missing else NuScenesFormatError
                    raise err(msg + hint) from e
                errors.append(msg)
                loaded.append(None)
        valid = np.array([a is not None for a in loaded], dtype=bool)
        shapes = {a.shape for a in loaded if a is not None}
        if len(shapes) > 1:
            sizes = {c: a.shape[:2] for c, a in zip(CAMERAS, loaded) if a is not None}
            raise NuScenesFormatError(
                f"sample {s['token']!r}: camera images differ in size {sizes} (H, W); all 6 must share one"
            )
        if errors:
            if shapes:
                hw = next(iter(shapes))[:2]
            else:
                sd = cam_sds[0]
                hw = (int(sd.get("height") or 900), int(sd.get("width") or 1600))
            for msg in errors:
                warnings.warn(f"sample {s['token']!r}: {msg}; zero-filled", MissingImageWarning, stacklevel=3)
            loaded = [a if a is not None else np.zeros((*hw, 3), dtype=np.uint8) for a in loaded]
        return np.stack(loaded), valid

    def _annotations(self, s: dict, lidar2global: np.ndarray) -> list[NuScenesAnnotation]:
        t = self._t
        rows, meta = [], []
        for token in self._anns_of_sample.get(s["token"], []):
            ann = t.get("sample_annotation", token)
            ref = f"sample_annotation {token!r}"
            inst = t.get("instance", ann["instance_token"], ref)
            category = t.get("category", inst["category_token"], f"instance {inst['token']!r}")["name"]
            attrs = ann["attribute_tokens"]
            if len(attrs) > 1:
                # As the devkit's detection GT loader, which refuses these too.
                raise NuScenesFormatError(
                    f"{ref} has {len(attrs)} attribute_tokens; nuScenes detection allows at most one"
                )
            attribute = t.get("attribute", attrs[0], ref)["name"] if attrs else None
            size = np.asarray(ann["size"], dtype=np.float64)
            if size.shape != (3,) or not np.all(size > 0):
                raise NuScenesFormatError(
                    f"{ref}: 'size' must be 3 positive numbers (w, l, h), got {ann['size']!r}"
                )
            translation = np.asarray(ann["translation"], dtype=np.float64)
            rotation = np.asarray(ann["rotation"], dtype=np.float64)
            if translation.shape != (3,) or rotation.shape != (4,) or not np.linalg.norm(rotation) > 1e-9:
                raise NuScenesFormatError(
                    f"{ref}: 'translation' must be 3 numbers and 'rotation' a non-zero quaternion "
                    f"(w, x, y, z), got {ann['translation']!r}, {ann['rotation']!r}"
                )
            rows.append((translation, size, rotation, self.box_velocity(token)))
            meta.append((token, ann, category, attribute))
        if not rows:
            return []
        translation, size, rotation, vel = (np.stack(c) for c in zip(*rows))
        # The devkit's detection GT and mmdet3d keep only the xy velocity.
        boxes = nusc_to_lidar(translation, size, rotation, vel[:, :2], lidar2global)
        return [
            NuScenesAnnotation(
                token=token,
                instance_token=ann["instance_token"],
                category=category,
                detection_class=CATEGORY_TO_CLASS.get(category),
                attribute=attribute,
                box=box,
                velocity_global=v,
                num_lidar_pts=int(ann["num_lidar_pts"]),
                num_radar_pts=int(ann["num_radar_pts"]),
            )
            for (token, ann, category, attribute), box, v in zip(meta, boxes, vel)
        ]

    def _camera_calibration(self, s: dict, cam_sds: list[dict], lidar2global: np.ndarray):
        global2lidar = np.linalg.inv(lidar2global)
        intrinsics, cam2lidar = np.zeros((len(CAMERAS), 3, 3)), np.zeros((len(CAMERAS), 4, 4))
        for i, (c, sd) in enumerate(zip(CAMERAS, cam_sds)):
            cam2ego, ego2global_cam = self._sd_transforms(sd)
            cam2lidar[i] = global2lidar @ ego2global_cam @ cam2ego
            cs = self._t.get("calibrated_sensor", sd["calibrated_sensor_token"])
            K = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
            scene = self._scene_of_sample[s["token"]]["name"]
            if K.shape != (3, 3):
                raise NuScenesFormatError(
                    f"{c} of sample {s['token']!r} (scene {scene!r}): calibrated_sensor {cs['token']!r} "
                    f"'camera_intrinsic' has shape {K.shape}, expected (3, 3)"
                )
            det = float(np.linalg.det(K)) if np.all(np.isfinite(K)) else float("nan")
            if not abs(det) > 1e-12 * max(float(np.abs(K).max()), 1e-12) ** 3:
                raise NuScenesFormatError(
                    f"intrinsics of {c} for sample {s['token']!r} (scene {scene!r}) are not invertible "
                    f"(det={det:.3g}); check 'camera_intrinsic' of calibrated_sensor {cs['token']!r}"
                )
            intrinsics[i] = K
        return intrinsics, cam2lidar

    def _ego_track(self, lidar_sd: dict, cam_sds: list[dict]) -> tuple[np.ndarray, np.ndarray]:
        """(ego_times (T,) int64 µs, ego_poses (T, 4, 4)): the ego poses of ``lidar_sd`` and of
        its ``prev`` chain back ``max_lag_s``, and of ``cam_sds``; sorted, one per timestamp
        (the first met wins: the LiDAR's). Times are the sample_data timestamps, the clock of
        ``timestamp`` and ``cam_timestamps``."""
        oldest = lidar_sd["timestamp"] - self.max_lag_s * 1e6
        chain, cur = [lidar_sd], lidar_sd
        while cur["prev"]:
            cur = self._t.get("sample_data", cur["prev"], f"sample_data {cur['token']!r} (prev)")
            if cur["timestamp"] < oldest:
                break
            chain.append(cur)
        poses: dict[int, np.ndarray] = {}
        for sd in chain + list(cam_sds):
            ts = int(sd["timestamp"])
            if ts not in poses:
                ref = f"sample_data {sd['token']!r}"
                poses[ts] = _rigid(self._t.get("ego_pose", sd["ego_pose_token"], ref), "ego_pose")
        times = sorted(poses)
        return np.array(times, dtype=np.int64), np.stack([poses[t] for t in times])

    def _build(
        self, s, lidar_sd, lidar2ego, ego2global, points, cam_sds, images, valid, true_cam_lag_s=None
    ) -> Sample:
        lidar2global = ego2global @ lidar2ego
        ego_times, ego_poses = self._ego_track(lidar_sd, cam_sds)
        intrinsics, cam2lidar = self._camera_calibration(s, cam_sds, lidar2global)
        anns = [a for a in self._annotations(s, lidar2global) if a.detection_class is not None]
        scene = self._scene_of_sample[s["token"]]
        return Sample(
            points=points,
            images=images,
            cam_names=CAMERAS,
            intrinsics=intrinsics,
            cam2lidar=cam2lidar,
            cam_timestamps=np.array([sd["timestamp"] for sd in cam_sds], dtype=np.int64),
            lidar2ego=lidar2ego,
            ego2global=ego2global,
            boxes=np.stack([a.box for a in anns]) if anns else np.zeros((0, 9)),
            labels=np.array([CLASS_TO_ID[a.detection_class] for a in anns], dtype=np.int64),
            attributes=np.array(
                [NO_ATTRIBUTE if a.attribute is None else ATTRIBUTE_TO_ID[a.attribute] for a in anns],
                dtype=np.int64,
            ),
            instance_ids=np.array([self._instance_id[a.instance_token] for a in anns], dtype=np.int64),
            num_lidar_pts=np.array([a.num_lidar_pts for a in anns], dtype=np.int64),
            num_radar_pts=np.array([a.num_radar_pts for a in anns], dtype=np.int64),
            timestamp=int(lidar_sd["timestamp"]),
            scene=scene["name"],
            token=s["token"],
            night="night" in str(scene["description"]).lower(),  # as night()
            image_valid=valid,
            ego_times=ego_times,
            ego_poses=ego_poses,
            true_cam_lag_s=true_cam_lag_s,
        )

    def _closest_earlier(self, key_sd: dict, lag_s: float, s: dict) -> str:
        """Token of the sample_data on ``key_sd``'s prev chain (itself included) closest to
        ``key_sd.timestamp - lag_s``; ties go to the more recent frame."""
        target = key_sd["timestamp"] - lag_s * 1e6
        best, best_d = key_sd, abs(key_sd["timestamp"] - target)
        cur = key_sd
        while cur["prev"] and cur["timestamp"] > target:
            cur = self._t.get("sample_data", cur["prev"], f"sample_data {cur['token']!r} (prev)")
            d = abs(cur["timestamp"] - target)
            if d < best_d:
                best, best_d = cur, d
        if best_d > self.lag_tolerance_s * 1e6:
            channel = self._channel_of_cs[key_sd["calibrated_sensor_token"]]
            scene = self._scene_of_sample[s["token"]]["name"]
            steps = (
                "no earlier frame (its prev chain is empty)"
                if not key_sd["prev"]
                else (f"its closest earlier frame is {best_d / 1e6:.3f} s from the target")
            )
            raise TemporalLagUnavailable(
                f"cannot lag {channel} by {lag_s:.3f} s for sample {s['token']!r} (scene {scene!r}): "
                f"{steps}, and lag_tolerance_s is {self.lag_tolerance_s:.3f} s. Temporal lag needs the "
                "nuScenes sweeps: download the 'sweeps' blobs and the full v1.0 tables (whose sample_data "
                "holds the sweep frames) for this version"
            )
        return best["token"]

    @cached_property
    def scene_names(self) -> list[str]:
        """Names of the scenes that have keyframes in this source, in order."""
        seen: dict[str, None] = {}
        for s in self._samples:
            seen.setdefault(self._scene_of_sample[s["token"]]["name"], None)
        return list(seen)
