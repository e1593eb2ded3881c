"""rerun recordings: LiDAR, cameras, boxes, BEV maps, instance matches and loss curves.

Entity layout (fixed; tests and the default blueprint rely on it):

- ``world``                     the LiDAR frame (right-handed, z up); class colours as an
                                ``AnnotationContext``
- ``world/lidar``               points, coloured by height
- ``world/cams/<CAM>``          camera pose (``cam2lidar``), ``Pinhole`` and ``Image``
- ``world/gt``                  GT boxes (class colours, labels)
- ``world/pred``                predicted boxes (class colours, "class score" labels)
- ``world/instances/...``       ContrastAlign instance matches (see ``log_instances``)
- ``world/gt_counterparts``     training steps: where the camera branch sees each GT object
- ``bev/<name>``                BEV maps as images (camera, lidar, fused, heatmap)
- ``train/<loss>``, ``eval/<metric>``  scalars (``train/``: every logged step; ``eval/``: the
                                final metrics, at the last training step); periodic validation
                                metrics go to ``val/<metric>``

Timelines: ``step`` (training: scalars, and every ``logger.viz_every`` steps the batch's first
sample with its BEV maps and instances), ``frame`` (evaluation frames) and ``timestamp``, each
evaluation frame's ``Sample.timestamp`` (the LiDAR capture time, µs since the epoch for nuScenes;
the synthetic world's clock starts at 0), so real frames sit at their time of day.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from contrastalign.classes import CAMERAS, CLASS_COLORS, CLASSES

__all__ = [
    "RerunRecorder",
    "RerunLogger",
    "recording_files",
    "recording_id_of",
    "default_blueprint",
    "camera_image_from_camera",
    "bev_to_rgb",
]


def default_blueprint(cam_names=CAMERAS, bev_names=("camera", "lidar", "fused", "heatmap")) -> rrb.Blueprint:
    """3-D view of the LiDAR frame, the 6 cameras with boxes projected, BEV maps, and the
    ``train/`` losses, ``val/`` periodic metrics and ``eval/`` final metrics as time series."""
    cams = [
        rrb.Spatial2DView(origin=f"world/cams/{c}", name=c, contents=["$origin/**", "world/**"])
        for c in cam_names
    ]
    bevs = [rrb.Spatial2DView(origin=f"bev/{b}", name=f"BEV {b}") for b in bev_names]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="LiDAR frame"),
                rrb.Grid(*cams, grid_columns=3),
                column_shares=[1, 1],
            ),
            rrb.Horizontal(
                rrb.Grid(*bevs, grid_columns=4),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="train", name="losses"),
                    rrb.TimeSeriesView(origin="val", name="validation (periodic)"),
                    rrb.TimeSeriesView(origin="eval", name="final metrics"),
                ),
                column_shares=[2, 1],
            ),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def camera_image_from_camera(K: np.ndarray, post_rot: np.ndarray, post_trans: np.ndarray) -> np.ndarray:
    """(3, 3) pinhole matrix of the *augmented* image: ``[post_rot_2x2 | post_trans] @ K``."""
    A = np.eye(3)
    A[:2, :2] = post_rot[:2, :2]
    A[:2, 2] = post_trans[:2]
    return A @ K


def _yaw_quaternions_xyzw(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], -1)


def _height_colours(z: np.ndarray) -> np.ndarray:
    t = np.clip((z + 2.5) / 5.0, 0, 1)
    return (np.stack([t, 1 - np.abs(2 * t - 1), 1 - t], -1) * 255).astype(np.uint8)


def bev_to_rgb(a: np.ndarray) -> np.ndarray:
    """A BEV map (H, W) or (C, H, W) -> (H, W, 3) uint8, rows = y flipped so +y is up."""
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 3:
        a = np.abs(a).mean(0) if a.shape[0] > 3 else np.moveaxis(a, 0, -1)
    lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
    a = (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)
    img = (np.clip(a, 0, 1) * 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.stack([img] * 3, -1)
    return np.ascontiguousarray(img[::-1])


class RerunRecorder:
    """Writes one ``.rrd`` file with the default blueprint (``blueprint``: another layout, e.g.
    ``viz/calib.py``'s)."""

    def __init__(
        self,
        path: str | Path,
        application_id: str = "contrastalign",
        recording_id: str | None = None,
        blueprint: rrb.Blueprint | None = None,
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self.rec.save(str(self.path), default_blueprint=blueprint or default_blueprint())
        self.rec.log(
            "world",
            rr.AnnotationContext(
                [rr.AnnotationInfo(id=i, label=name, color=CLASS_COLORS[i]) for i, name in enumerate(CLASSES)]
            ),
            static=True,
        )
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # ------------------------------------------------------------------ time
    def set_frame(self, frame: int, timestamp_us: int | None = None) -> None:
        """Evaluation frame ``frame``; with ``timestamp_us`` (``Sample.timestamp``) also on the
        ``timestamp`` timeline."""
        self.rec.reset_time()
        self.rec.set_time("frame", sequence=int(frame))
        if timestamp_us is not None:
            self.rec.set_time("timestamp", timestamp=np.datetime64(int(timestamp_us), "us"))

    def set_step(self, step: int) -> None:
        self.rec.reset_time()
        self.rec.set_time("step", sequence=int(step))

    # ------------------------------------------------------------------ logging
    def log_points(self, points: np.ndarray, entity: str = "world/lidar") -> None:
        pts = np.asarray(points, dtype=np.float32)
        self.rec.log(entity, rr.Points3D(pts[:, :3], colors=_height_colours(pts[:, 2]), radii=0.04))

    def log_cameras(
        self, images, intrinsics, cam2lidar, post_rot=None, post_trans=None, lidar_aug=None, cam_names=CAMERAS
    ):
        """Camera poses in the (augmented) LiDAR frame, pinholes of the images as given, images.

        images: (6, H, W, 3) uint8; intrinsics (6, 3, 3); cam2lidar (6, 4, 4).
        """
        n = len(cam_names)
        post_rot = np.tile(np.eye(3), (n, 1, 1)) if post_rot is None else post_rot
        post_trans = np.zeros((n, 3)) if post_trans is None else post_trans
        lidar_aug = np.eye(4) if lidar_aug is None else lidar_aug
        for c, name in enumerate(cam_names):
            pose = np.asarray(lidar_aug, dtype=np.float64) @ np.asarray(cam2lidar[c], dtype=np.float64)
            H, W = images[c].shape[:2]
            entity = f"world/cams/{name}"
            self.rec.log(entity, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
            K = camera_image_from_camera(
                np.asarray(intrinsics[c]), np.asarray(post_rot[c]), np.asarray(post_trans[c])
            )
            self.rec.log(
                entity,
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=[W, H],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=1.0,
                ),
            )
            self.rec.log(entity, rr.Image(np.ascontiguousarray(images[c])).compress(jpeg_quality=85))

    def log_boxes(
        self, entity: str, boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray | None = None
    ) -> None:
        """(M, >=7) LiDAR-frame boxes with class ids; labels "class" or "class 0.87"."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, boxes.shape[-1] if len(boxes) else 9)
        labels = np.asarray(labels, dtype=np.int64).reshape(-1)
        if scores is None:
            text = [CLASSES[i] for i in labels]
        else:
            text = [f"{CLASSES[i]} {s:.2f}" for i, s in zip(labels, np.asarray(scores).reshape(-1))]
        self.rec.log(
            entity,
            rr.Boxes3D(
                centers=boxes[:, :3],
                half_sizes=boxes[:, 3:6] / 2,
                quaternions=_yaw_quaternions_xyzw(boxes[:, 6]),
                class_ids=labels,
                labels=text,
                show_labels=False,
            ),
        )

    def log_bev(self, name: str, bev: np.ndarray) -> None:
        self.rec.log(f"bev/{name}", rr.Image(bev_to_rgb(bev)))

    def log_scalar(self, name: str, value: float) -> None:
        self.rec.log(name, rr.Scalars(float(value)))

    def log_sample(self, sample, frame: int) -> None:
        """Everything a ``Sample`` holds: points, the 6 cameras, GT boxes."""
        self.set_frame(frame, sample.timestamp)
        self.log_points(sample.points)
        self.log_cameras(
            sample.images,
            sample.intrinsics,
            sample.cam2lidar,
            sample.post_rot,
            sample.post_trans,
            sample.lidar_aug,
            sample.cam_names,
        )
        self.log_boxes("world/gt", sample.boxes, sample.labels)

    def log_instances(self, viz: dict, frame: int | None = None) -> None:
        """An instance fusion's proposals, candidates and matches, from its ``viz`` entry for one
        sample (``ContrastAlignFusion._viz``, ``ContrastAlignLocalFusion._viz``).

        Keys (NumPy arrays, LiDAR frame): ``lidar_boxes`` (N, >=7); ``camera_boxes`` (M, >=7)
        (optional: camera proposals); ``candidate_xy`` (N, K, 2) each LiDAR instance's retrieval
        candidates (NaN padding), ``match_slot`` (N,) the chosen one or -1, ``similarity`` (N,);
        training only: ``train_lidar_xy`` (P, 2) the loss's anchors, ``train_positive_xy`` (P, 2)
        their positives (NaN: none), ``train_negative_xy`` (P, K', 2) their negatives (NaN
        padding). Matches are lines from a LiDAR instance to its match, labelled with the
        similarity and coloured from red (0) to green (1); candidates are thin grey lines.
        """
        if frame is not None:
            self.set_frame(frame)
        lb = np.asarray(viz.get("lidar_boxes", np.zeros((0, 9))), dtype=np.float64).reshape(-1, 9)
        cb = np.asarray(viz.get("camera_boxes", np.zeros((0, 9))), dtype=np.float64).reshape(-1, 9)
        z = 0.2

        def lift(xy):
            xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
            return np.c_[xy, np.full(len(xy), z)]

        lc = lift(lb[:, :2])
        self.rec.log("world/instances/lidar", rr.Points3D(lc, colors=[0, 200, 255], radii=0.25))
        self.rec.log("world/instances/camera", rr.Points3D(lift(cb[:, :2]), colors=[255, 120, 0], radii=0.25))
        for name, boxes, colour in (("lidar_boxes", lb, [0, 200, 255]), ("camera_boxes", cb, [255, 120, 0])):
            if len(boxes):
                self.rec.log(
                    f"world/instances/{name}",
                    rr.Boxes3D(
                        centers=boxes[:, :3],
                        half_sizes=boxes[:, 3:6] / 2,
                        quaternions=_yaw_quaternions_xyzw(boxes[:, 6]),
                        colors=colour,
                    ),
                )
        cand = np.asarray(viz.get("candidate_xy", np.zeros((len(lb), 0, 2))), dtype=np.float64)
        cand = cand.reshape(len(lb), -1, 2)
        slot = np.asarray(viz.get("match_slot", np.full(len(lb), -1))).reshape(-1)
        sim = np.asarray(viz.get("similarity", np.zeros(len(lb)))).reshape(-1)
        sel = np.flatnonzero(slot >= 0)
        strips = [np.stack([lc[i], lift(cand[i, slot[i]])[0]]) for i in sel]
        colours = [
            (int(255 * (1 - max(0.0, min(1.0, sim[i])))), int(255 * max(0.0, min(1.0, sim[i]))), 60)
            for i in sel
        ]
        self.rec.log(
            "world/instances/matches",
            rr.LineStrips3D(strips, colors=colours, labels=[f"{sim[i]:.2f}" for i in sel], radii=0.08),
        )
        cstrips = [
            np.stack([lc[i], lift(c)[0]]) for i in range(len(cand)) for c in cand[i] if np.isfinite(c).all()
        ]
        self.rec.log(
            "world/instances/candidates", rr.LineStrips3D(cstrips, colors=[150, 150, 150], radii=0.02)
        )
        if "train_lidar_xy" in viz:
            anchors = lift(viz["train_lidar_xy"])
            pos = np.asarray(viz["train_positive_xy"], dtype=np.float64).reshape(-1, 2)
            neg = np.asarray(viz["train_negative_xy"], dtype=np.float64).reshape(len(pos), -1, 2)
            self.rec.log(
                "world/instances/positives",
                rr.LineStrips3D(
                    [
                        np.stack([anchors[p], lift(pos[p])[0]])
                        for p in range(len(pos))
                        if np.isfinite(pos[p]).all()
                    ],
                    colors=[0, 255, 0],
                    radii=0.05,
                ),
            )
            self.rec.log(
                "world/instances/negatives",
                rr.LineStrips3D(
                    [
                        np.stack([anchors[p], lift(q)[0]])
                        for p in range(len(neg))
                        for q in neg[p]
                        if np.isfinite(q).all()
                    ],
                    colors=[255, 0, 0],
                    radii=0.03,
                ),
            )

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def recording_files(run_dir: str | Path) -> list[Path]:
    """A run's recording files in the order they were written: ``recording.rrd``, then one
    ``recording.<n>.rrd`` per resume (n = 1, 2, ...), all parts of one recording (one id)."""
    run_dir = Path(run_dir)
    parts = []
    for p in run_dir.glob("recording.*.rrd"):
        n = p.name[len("recording.") : -len(".rrd")]
        if n.isdigit():
            parts.append((int(n), p))
    first = [run_dir / "recording.rrd"] if (run_dir / "recording.rrd").exists() else []
    return first + [p for _, p in sorted(parts)]


def recording_id_of(path: str | Path) -> str | None:
    """The recording id stored in an .rrd file, or None where it cannot be read (e.g. a file cut
    short when its run was killed)."""
    import warnings

    import rerun.chunk as rc

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer": a file written by a stream, still readable
            entries = rc.RrdReader(str(path)).recordings()
    except (OSError, RuntimeError, ValueError):
        return None
    return entries[0].recording_id if entries else None


class RerunLogger:
    """The ``Logger`` interface over a ``RerunRecorder`` (one recording per run).

    ``recording_id``: continue that recording (a resumed run writes its own file,
    ``recording.<n>.rrd``, with the first file's id: the viewer opens the files as one recording,
    ``rerun recording.rrd recording.1.rrd``); None starts a new one."""

    def __init__(self, path: str | Path, max_frames: int = 4, recording_id: str | None = None):
        self.recorder = RerunRecorder(path, recording_id=recording_id)
        self.max_frames = int(max_frames)
        self.last_step = 0

    @property
    def path(self) -> Path:
        return self.recorder.path

    @property
    def recording_id(self) -> str:
        return str(self.recorder.rec.get_recording_id())

    def flush(self) -> None:
        """Write what is logged so far to the file (at each checkpoint: what a resumed run's
        recording continues from is then on disk)."""
        self.recorder.rec.flush()

    def log_scalars(self, scalars: dict[str, float], step: int) -> None:
        self.last_step = max(self.last_step, int(step))
        self.recorder.set_step(step)
        for k, v in scalars.items():
            self.recorder.log_scalar(k, v)

    def log_bev(self, maps: dict[str, np.ndarray], step: int) -> None:
        self.recorder.set_step(step)
        for name, m in maps.items():
            self.recorder.log_bev(name, m)

    def log_eval_frame(self, frame: int, data) -> None:
        if frame >= self.max_frames:
            return
        r = self.recorder
        r.set_frame(frame, data.get("timestamp"))
        r.log_points(data["points"])
        r.log_cameras(
            data["images"],
            data["intrinsics"],
            data["cam2lidar"],
            data.get("post_rot"),
            data.get("post_trans"),
            data.get("lidar_aug"),
        )
        r.log_boxes("world/gt", data["gt_boxes"], data["gt_labels"])
        r.log_boxes("world/pred", data["pred_boxes"], data["pred_labels"], data["pred_scores"])
        for name, m in (data.get("bev") or {}).items():
            r.log_bev(name, m)
        if data.get("instances"):
            r.log_instances(data["instances"])

    def log_train_frame(self, step: int, data) -> None:
        """A training step as the model saw it (``engine/hooks.py:train_frame``), on the ``step``
        timeline: the LiDAR points, GT boxes and their camera counterparts, the BEV maps, and an
        instance fusion's proposals, positives, negatives and matches."""
        r = self.recorder
        r.set_step(step)
        r.log_points(data["points"])
        r.log_boxes("world/gt", data["gt_boxes"], data["gt_labels"])
        cp = np.asarray(data.get("gt_counterparts", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        cp = cp[np.isfinite(cp).all(1)]
        r.rec.log("world/gt_counterparts", rr.Points3D(cp, colors=[255, 0, 255], radii=0.3))
        for name, m in (data.get("bev") or {}).items():
            r.log_bev(name, m)
        if data.get("instances"):
            r.log_instances(data["instances"])

    def log_hparams(self, hparams, metrics) -> None:
        """The final metrics as ``eval/<metric>`` scalars at the last step (hparams are
        TensorBoard's business; non-finite values, e.g. an RCE of a 0-mAP model, are skipped)."""
        self.recorder.set_step(self.last_step)
        for k, v in metrics.items():
            if v is not None and np.isfinite(v):
                self.recorder.log_scalar(f"eval/{k}", v)

    def close(self) -> None:
        self.recorder.close()
