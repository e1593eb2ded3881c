"""The nuScenes detection results file ("submission format"), written and read, in NumPy only.

The format (nuscenes-devkit ``eval/detection``, https://www.nuscenes.org/object-detection)::

    {"meta": {"use_camera": bool, "use_lidar": bool, "use_radar": bool, "use_map": bool,
              "use_external": bool},
     "results": {sample_token: [{"sample_token": str,
                                 "translation": [x, y, z],      # box centre, global frame (m)
                                 "size": [w, l, h],             # m
                                 "rotation": [w, x, y, z],      # quaternion, global frame
                                 "velocity": [vx, vy],          # global frame (m/s)
                                 "detection_name": str,         # classes.CLASSES
                                 "detection_score": float,
                                 "attribute_name": str}, ...]}} # classes.ATTRIBUTES or ""

A sample holds at most 500 boxes, and the file covers every sample of the evaluated split (the
devkit asserts both). Boxes come in as ``SamplePredictions`` in the **global** frame, the 9-number
``(x, y, z, l, w, h, yaw, vx, vy)`` of ``metrics.py``: ``SamplePredictions.transformed(
lidar2global)`` takes LiDAR-frame detections there, rotating heading and velocity as ``(a, b, 0)``
as mmdet3d does. The rotation written is the quaternion of that yaw about the global z axis; the
devkit reads a box's yaw back as the heading of its rotated x axis (``quaternion_yaw``), which
gives the same yaw.

Sample order is kept both ways: the metric breaks score ties by it, as the devkit does by the
file's order (docs/evaluation.md, "Sample order and ties"). This module imports only NumPy and
the standard library besides ``contrastalign.classes`` and ``metrics``, so ``tools/parity`` can use it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from contrastalign.classes import ATTRIBUTE_TO_ID, ATTRIBUTES, CLASSES, NO_ATTRIBUTE
from contrastalign.evaluation.metrics import SamplePredictions, default_attributes

__all__ = [
    "MAX_BOXES_PER_SAMPLE",
    "META_KEYS",
    "ResultsFormatError",
    "results_meta",
    "sample_results",
    "write_results",
    "read_results",
    "yaw_to_quaternion",
    "quaternion_yaw",
]

# devkit detection_cvpr_2019.json "max_boxes_per_sample" (load_prediction asserts it).
MAX_BOXES_PER_SAMPLE = 500
# The meta block of a submission (nuScenes detection task, "Results format").
META_KEYS = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")
_BOX_FIELDS = (
    "sample_token",
    "translation",
    "size",
    "rotation",
    "velocity",
    "detection_name",
    "detection_score",
    "attribute_name",
)


class ResultsFormatError(ValueError):
    """A results file is malformed; the message names the file, the sample and the field."""


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """(K,) yaw about +z (rad) -> (K, 4) unit quaternions ``(w, x, y, z)``."""
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    zeros = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], -1)


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """(K, 4) quaternions ``(w, x, y, z)`` (normalised here) -> (K,) yaw: the heading of the
    rotated x axis in the xy plane, as the devkit's ``quaternion_yaw``."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    # First column of the rotation matrix: R[0, 0] and R[1, 0].
    return np.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def results_meta(
    use_camera: bool,
    use_lidar: bool,
    use_radar: bool = False,
    use_map: bool = False,
    use_external: bool = False,
) -> dict[str, bool]:
    """The ``meta`` block: which inputs the detector used (``use_external``: data from outside
    nuScenes, e.g. pretrained backbone weights)."""
    values = (use_camera, use_lidar, use_radar, use_map, use_external)
    return {k: bool(v) for k, v in zip(META_KEYS, values)}


def sample_results(
    token: str,
    pred: SamplePredictions,
    max_boxes: int = MAX_BOXES_PER_SAMPLE,
    attr_speed_threshold: float = 0.2,
) -> list[dict]:
    """The results-file entries of one sample.

    Args:
        token: the sample token.
        pred: the sample's detections in the global frame (``SamplePredictions.transformed``).
            Without attributes, each box gets mmdet3d's from its class and speed
            (``metrics.default_attributes``, the same rule the metric applies).
        max_boxes: at most this many boxes are written: the highest-scoring ones, kept in
            their order (with a warning naming the sample).

    Raises:
        ResultsFormatError: a non-finite box or score, a non-positive size, a bad label.
    """
    boxes = np.asarray(pred.boxes, dtype=np.float64).reshape(-1, 9)
    scores = np.asarray(pred.scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(pred.labels, dtype=np.int64).reshape(-1)
    if not (len(boxes) == len(scores) == len(labels)):
        raise ResultsFormatError(
            f"sample {token!r}: {len(boxes)} boxes, {len(scores)} scores and {len(labels)} labels; "
            "give one score and one label per box"
        )
    if not np.all(np.isfinite(boxes)) or not np.all(np.isfinite(scores)):
        raise ResultsFormatError(
            f"sample {token!r}: boxes and scores must be finite (velocity included) to be written"
        )
    if len(boxes) and np.any(boxes[:, 3:6] <= 0):
        raise ResultsFormatError(f"sample {token!r}: box sizes (l, w, h) must be > 0")
    if len(labels) and (labels.min() < 0 or labels.max() >= len(CLASSES)):
        raise ResultsFormatError(f"sample {token!r}: labels must be class ids in [0, {len(CLASSES)})")
    attrs = (
        default_attributes(boxes, labels, attr_speed_threshold)
        if pred.attributes is None
        else np.asarray(pred.attributes, dtype=np.int64).reshape(-1)
    )
    keep = np.arange(len(boxes))
    if len(boxes) > max_boxes:
        top = np.argsort(-scores, kind="stable")[:max_boxes]
        keep = np.sort(top)
        warnings.warn(
            f"sample {token!r}: {len(boxes)} detections, the nuScenes results format allows "
            f"{max_boxes}; writing the {max_boxes} highest-scoring",
            stacklevel=2,
        )
    quats = yaw_to_quaternion(boxes[:, 6])
    out = []
    for i in keep.tolist():
        b = boxes[i]
        out.append(
            {
                "sample_token": token,
                "translation": [float(b[0]), float(b[1]), float(b[2])],
                "size": [float(b[4]), float(b[3]), float(b[5])],
                "rotation": [float(v) for v in quats[i]],
                "velocity": [float(b[7]), float(b[8])],
                "detection_name": CLASSES[int(labels[i])],
                "detection_score": float(scores[i]),
                "attribute_name": "" if attrs[i] == NO_ATTRIBUTE else ATTRIBUTES[int(attrs[i])],
            }
        )
    return out


def write_results(
    path: str | os.PathLike, predictions: Mapping[str, SamplePredictions], meta: Mapping
) -> Path:
    """Write a results file: ``predictions`` maps sample token -> global-frame detections, in the
    order the file lists them. Written atomically (temporary file, then rename)."""
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise ResultsFormatError(f"results meta lacks {missing}; build it with results_meta(...)")
    path = Path(path)
    doc = {
        "meta": {k: bool(meta[k]) for k in META_KEYS},
        "results": {str(t): sample_results(str(t), p) for t, p in predictions.items()},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _fail(path: Path, where: str, msg: str) -> None:
    raise ResultsFormatError(f"results file {path}: {where}: {msg}")


def _numbers(box: dict, name: str, n: int, path: Path, where: str) -> list[float]:
    v = box[name]
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(isinstance(x, (int, float)) for x in v):
        _fail(path, where, f"'{name}' must be a list of {n} numbers, got {v!r}")
    return [float(x) for x in v]


def read_results(
    path: str | os.PathLike, max_boxes: int | None = MAX_BOXES_PER_SAMPLE
) -> tuple[dict, dict[str, SamplePredictions]]:
    """Read a results file: ``(meta, {sample_token: SamplePredictions})`` in the file's order,
    global frame, with the file's attributes (``-1`` for ``""``).

    Checked as the devkit's ``load_prediction`` and ``DetectionBox`` check it, plus: each box's
    ``sample_token`` equals its key, sizes are > 0 and the velocity is finite.

    Raises:
        FileNotFoundError: no file at ``path``.
        ResultsFormatError: anything malformed, naming the sample, the box and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"results file {path} does not exist; write one with contrastalign-eval ... results_json={path}"
        )
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except json.JSONDecodeError as e:
        raise ResultsFormatError(f"results file {path} is not valid JSON ({e})") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("results"), dict):
        _fail(path, "top level", "needs a 'results' object mapping sample tokens to lists of boxes")
    if not isinstance(doc.get("meta"), dict):
        _fail(path, "top level", f"needs a 'meta' object with {list(META_KEYS)}")
    out: dict[str, SamplePredictions] = {}
    for token, boxes in doc["results"].items():
        if not isinstance(boxes, list):
            _fail(path, f"sample {token!r}", "must map to a list of boxes")
        if max_boxes is not None and len(boxes) > max_boxes:
            _fail(
                path,
                f"sample {token!r}",
                f"{len(boxes)} boxes, the nuScenes detection benchmark allows at most {max_boxes}",
            )
        rows, scores, labels, attrs = [], [], [], []
        for i, box in enumerate(boxes):
            where = f"sample {token!r}, box {i}"
            if not isinstance(box, dict):
                _fail(path, where, "must be an object")
            missing = [k for k in _BOX_FIELDS if k not in box]
            if missing:
                _fail(path, where, f"lacks {missing}")
            if box["sample_token"] != token:
                _fail(
                    path,
                    where,
                    f"'sample_token' is {box['sample_token']!r}, but the box is listed under {token!r}",
                )
            t = _numbers(box, "translation", 3, path, where)
            w, l, h = _numbers(box, "size", 3, path, where)
            q = _numbers(box, "rotation", 4, path, where)
            v = _numbers(box, "velocity", 2, path, where)
            if not all(math.isfinite(x) for x in (*t, w, l, h, *q, *v)):
                _fail(path, where, "translation, size, rotation and velocity must be finite")
            if min(w, l, h) <= 0:
                _fail(path, where, f"'size' must be positive (w, l, h), got {[w, l, h]}")
            if math.sqrt(sum(x * x for x in q)) < 1e-9:
                _fail(path, where, "'rotation' is the zero quaternion")
            name, attr = box["detection_name"], box["attribute_name"]
            if name not in CLASSES:
                _fail(
                    path, where, f"'detection_name' {name!r} is not a detection class; one of {list(CLASSES)}"
                )
            if attr != "" and attr not in ATTRIBUTE_TO_ID:
                _fail(
                    path,
                    where,
                    f"'attribute_name' {attr!r} is not an attribute; one of {list(ATTRIBUTES)} or ''",
                )
            score = box["detection_score"]
            if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
                _fail(path, where, f"'detection_score' must be a finite number, got {score!r}")
            rows.append([*t, l, w, h, float(quaternion_yaw(np.array(q))[0]), *v])
            scores.append(float(score))
            labels.append(CLASSES.index(name))
            attrs.append(NO_ATTRIBUTE if attr == "" else ATTRIBUTE_TO_ID[attr])
        out[str(token)] = SamplePredictions(
            boxes=np.array(rows, dtype=np.float64).reshape(-1, 9),
            scores=np.array(scores, dtype=np.float64),
            labels=np.array(labels, dtype=np.int64),
            attributes=np.array(attrs, dtype=np.int64),
        )
    return dict(doc["meta"]), out
