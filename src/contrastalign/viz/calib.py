"""The rerun recording of ``contrastalign-calib``: each camera's image with the LiDAR projected by
the told and by the corrected calibration, side by side, and the camera poses in 3-D.

Entity layout (the default blueprint and tests/cli/test_calib.py rely on it), on the ``frame``
timeline (and ``timestamp``, the sample's LiDAR time, as ``viz/rerun.py`` does):

- ``calib/<CAM>/told``, ``calib/<CAM>/corrected``   the camera's image, twice
- ``calib/<CAM>/<told|corrected>/lidar``            the LiDAR points projected with that
                                                     calibration (``Points2D``, image pixels),
                                                     coloured by depth: red near, blue far
- ``calib/report``                                   the frame's printed table (``TextDocument``)
- ``world/lidar``                                    the points in the (un-augmented) LiDAR frame
- ``world/<told|corrected|true>/<CAM>``              that calibration's camera pose
                                                     (``Transform3D``) and ``Pinhole`` frustum:
                                                     told red, corrected green, true white
                                                     (true only where the truth is known)

The told pose is drawn as told: an ``entries``-corrupted rotation block that is not a rotation
shows as a sheared frustum, which is what the detector would have used.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from contrastalign.geometry.transforms import project_to_image
from contrastalign.viz.rerun import RerunRecorder, camera_image_from_camera

__all__ = ["CalibRecorder", "calib_blueprint", "projected_points", "depth_colours"]

# The two calibrations each camera is drawn with, and their frustum colours in 3-D.
VIEWS = ("told", "corrected")
_POSE_COLOURS = {"told": (230, 60, 60), "corrected": (60, 220, 90), "true": (255, 255, 255)}
# Depth (m) of the far end of the colour ramp; the displacement measure stops at 80 m as well.
_FAR_M = 60.0


def calib_blueprint(cam_names: Sequence[str]) -> rrb.Blueprint:
    """Per camera, its told and corrected views side by side (a 2 x 3 grid of camera pairs); the
    3-D poses and the frame's table beside them."""
    pairs = [
        rrb.Horizontal(
            *[rrb.Spatial2DView(origin=f"calib/{c}/{v}", name=f"{c} {v}") for v in VIEWS],
            name=c,
        )
        for c in cam_names
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*pairs, grid_columns=2),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="LiDAR and camera poses"),
                rrb.TextDocumentView(origin="calib/report", name="estimate"),
                row_shares=[2, 1],
            ),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def depth_colours(depth: np.ndarray) -> np.ndarray:
    """(N,) depths (m) -> (N, 3) uint8, red at 0 through green to blue at ``_FAR_M`` and beyond."""
    t = np.clip(np.asarray(depth, dtype=np.float64) / _FAR_M, 0.0, 1.0)
    return (np.stack([1 - t, 1 - np.abs(2 * t - 1), t], -1) * 255).astype(np.uint8)


def projected_points(
    points: np.ndarray,
    cam2lidar: np.ndarray,
    image_from_camera: np.ndarray,
    size: tuple[int, int],
    max_depth: float = 80.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(uv, depth)`` of LiDAR points (N, >=3) (the frame of ``cam2lidar``) projected into one
    image with ``cam2lidar`` (4, 4; any 3x3 block) and ``image_from_camera`` (3, 3): (M, 2) pixels
    and (M,) depths (m) of the points 0.5 m < depth < ``max_depth`` in front of the camera that
    fall inside the image of ``size`` (H, W), as ``data/misalign.camera_displacements`` selects
    them."""
    H, W = size
    pts = np.c_[np.asarray(points, dtype=np.float64)[:, :3], np.ones(len(points))]
    cam = (pts @ np.linalg.inv(np.asarray(cam2lidar, dtype=np.float64)).T)[:, :3]
    uv, z = project_to_image(cam, image_from_camera)
    with np.errstate(invalid="ignore"):
        ok = (z > 0.5) & (z < max_depth) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return uv[ok], z[ok]


class CalibRecorder:
    """Writes the ``.rrd`` of a ``contrastalign-calib`` run, with ``calib_blueprint``."""

    def __init__(self, path: str | Path, cam_names: Sequence[str]):
        self.cam_names = tuple(cam_names)
        self.recorder = RerunRecorder(
            path, application_id="contrastalign-calib", blueprint=calib_blueprint(self.cam_names)
        )
        self.rec = self.recorder.rec

    def log_frame(
        self,
        frame: int,
        sample,
        told: np.ndarray,
        corrected: np.ndarray,
        truth: np.ndarray | None = None,
        report: str = "",
    ) -> None:
        """One frame: ``sample`` (a ``Sample``; its images as stored) drawn with the ``told`` and
        ``corrected`` calibrations (C, 4, 4, camera -> the un-augmented LiDAR frame), the
        ``truth`` poses where known, and ``report`` (the frame's table)."""
        self.recorder.set_frame(frame, sample.timestamp)
        pts = np.c_[np.asarray(sample.points[:, :3], dtype=np.float64), np.ones(len(sample.points))]
        pts = (pts @ np.linalg.inv(sample.lidar_aug).T)[:, :3]
        self.recorder.log_points(pts)
        poses = {"told": told, "corrected": corrected}
        if truth is not None:
            poses["true"] = truth
        for c, name in enumerate(sample.cam_names):
            image = np.ascontiguousarray(sample.images[c])
            H, W = image.shape[:2]
            P = camera_image_from_camera(
                np.asarray(sample.intrinsics[c]),
                np.asarray(sample.post_rot[c]),
                np.asarray(sample.post_trans[c]),
            )
            # Image pixels are scene units in a 2-D view: a 2 px dot on a 1600 px image, 1 on 352.
            radius = max(1.0, W / 800.0)
            for view in VIEWS:
                uv, depth = projected_points(pts, poses[view][c], P, (H, W))
                entity = f"calib/{name}/{view}"
                self.rec.log(entity, rr.Image(image).compress(jpeg_quality=85))
                self.rec.log(f"{entity}/lidar", rr.Points2D(uv, colors=depth_colours(depth), radii=radius))
            for kind, T in poses.items():
                T = np.asarray(T[c], dtype=np.float64)
                entity = f"world/{kind}/{name}"
                self.rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
                self.rec.log(
                    entity,
                    rr.Pinhole(
                        image_from_camera=P,
                        resolution=[W, H],
                        camera_xyz=rr.ViewCoordinates.RDF,
                        image_plane_distance=1.0,
                        color=_POSE_COLOURS[kind],
                    ),
                )
        if report:
            self.rec.log("calib/report", rr.TextDocument(report))

    def close(self) -> None:
        self.recorder.close()
