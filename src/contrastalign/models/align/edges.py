"""``EdgeAligner``: a targetless estimate of each frame's calibration error and camera time
offset, from the frame's own LiDAR and images, needing no training (NumPy).

In the spirit of Levinson & Thrun (RSS 2013): a candidate calibration scores how well the
frame's LiDAR edges (depth discontinuities and reflectivity steps along the rings,
``features.lidar_edges``) fall on image edges (``scorer.EdgeScorer``). The search, per frame:

1. **Structure** (``structure.classify_told``). A told rotation block that is not a rotation
   carries ``entries`` noise: shared by the six cameras (``graphbev_code``), its rotation is
   recovered exactly from the told matrices; per camera (``dong2023``), the nearest rotation
   removes most of it. Rigid told blocks say nothing.
2. **Camera time offset.** If the frame carries the ego's motion, a lag in ``[0, max_lag_s]``
   moves every camera by the ego motion between its timestamp and that much earlier
   (``data/ego_motion.py``); a grid then a compass search over the lag, kept if it wins.
3. **One correction shared by the cameras**: the told error of ``graphbev_code`` and of the
   training augmentation. A coarse grid over the translation (``translation_range_m``) and,
   unless the structure fixed it, the rotation (``rotation_range_deg``), then compass searches
   from the best local maxima, coarse (blurred edges, wide kernel) to fine.
4. **One correction per camera** on top: the error of ``dong2023`` and of the continuous
   preset. Skipped in ``share=auto`` when step 1 found a shared ``entries`` error (the shared
   model is then known to hold), skipped with ``share=shared``; ``share=per_camera`` skips 3.

Every image-based step is **accepted only if it beats what it started from by a margin**
(``margin`` relative, ``min_gain`` absolute, on the fine score), and a camera whose final score
is below its told calibration's is returned as told: a correct calibration is never made worse
by the search. Cameras without usable evidence (no image, a black or NaN image, too few LiDAR
edge points in view) keep the told calibration with confidence 0 and a warning.

Distances are in image pixels scaled by ``unit``: 1 at the bench image size; on larger images
the LiDAR's azimuth step spans more pixels and every kernel and step grows with it.
"""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Sequence

import numpy as np

from contrastalign.config.choices import AlignShare
from contrastalign.data.ego_motion import interpolate_poses
from contrastalign.models.align.features import grey, image_edges, lidar_edges
from contrastalign.models.align.params import apply_correction, correction_between
from contrastalign.models.align.scorer import EdgeScorer
from contrastalign.models.align.search import grid_local_maxima, pattern_search
from contrastalign.models.align.structure import ToldStructure, classify_told
from contrastalign.models.align.types import AlignFrame, AlignmentEstimate

__all__ = ["EdgeAligner", "AlignmentWarning"]


class AlignmentWarning(UserWarning):
    """An aligner could not use part of a frame (and kept the told calibration there)."""


# The LiDAR azimuth step spans about this many pixels at the bench image size (352 wide).
_BENCH_STEP_PX = 1.6
# Grid points per axis of the shared translation grid, and local maxima refined.
_TRANSLATION_GRID = 9
_CAMERA_ROTATION_GRID = 7
# The decoy rotation of ``evidence`` (degrees): well outside any basin the searches explore.
_DECOY_DEG = 3.0
_STARTS = 3


class EdgeAligner:
    """The edge-based estimator; its constructor arguments are the ``align=edges`` config.

    Args:
        share: ``auto`` (shared, then per camera unless the structure proved a shared error),
            ``shared`` (one correction for all cameras), ``per_camera`` (one per camera only).
        orthonormal: use the told rotation blocks' structure (step 1).
        estimate_lag: search a camera time offset (step 2) where the frame carries ego motion.
        max_lag_s: the largest lag searched (the benchmark's temporal severities reach 0.5 s).
        lag_step_s: the lag grid's step.
        translation_range_m: half-width of the shared translation grid (``graphbev_code``: a
            0.2 m std per axis).
        rotation_range_deg: half-width of the shared rotation grid where the structure does not
            fix the rotation (0: no rotation grid; ``graphbev_code:rigid`` needs about 35).
        camera_rotation_range_deg: half-width of each camera's own rotation grid.
        blur: Gaussian blurs (pixels, at the bench size) of the coarse-to-fine edge levels.
        edge_keep: the share of pixels kept as edges (the strongest gradients).
        max_width: images wider than this are area-downsampled for edge extraction.
        margin, min_gain: a spatial search step is accepted when its fine score exceeds the
            start's by ``margin`` (relative) and ``min_gain`` (absolute; the score counts about
            one per LiDAR edge point on an edge). On clean bench frames a free per-camera search
            gains under 0.18 and 3.2 (90th percentiles), on ``dong2023`` s3 frames over 0.25 and
            4.8 (10th percentiles).
        lag_margin: the relative gain a camera time offset must bring (it moves every camera
            along the ego's path, which can mimic a spatial error, so it needs more).
        model_margin: a camera's rotation-and-translation fit replaces its rotation-only fit
            when it scores this much (relative) higher.
        aligned_rate: a frame whose told calibration (after the structural step) already puts
            this share of its LiDAR edge points on image edges is left as it is: no search
            runs. On the bench world the share is 0.59-0.73 on clean frames and at most 0.50
            under the benchmark's corruptions (``dong2023`` s1 included; 0.47-0.64 for a 0.3
            degree rotation, which is then often left alone).
        evidence_ratio: a camera's own correction is accepted only where its match rate is this
            many times the rate at decoys 3 degrees away (the images' chance level): on a
            cluttered image a search always finds more edges somewhere (``_Run.evidence``).
        min_features: LiDAR edge points a camera needs in view to be estimated.
    """

    def __init__(
        self,
        share: AlignShare = AlignShare.auto,
        orthonormal: bool = True,
        estimate_lag: bool = True,
        max_lag_s: float = 0.5,
        lag_step_s: float = 0.02,
        translation_range_m: float = 0.6,
        rotation_range_deg: float = 3.0,
        camera_rotation_range_deg: float = 1.5,
        blur: Sequence[float] = (1.5, 0.7),
        edge_keep: float = 0.15,
        max_width: int = 800,
        margin: float = 0.2,
        min_gain: float = 4.0,
        lag_margin: float = 0.3,
        model_margin: float = 0.1,
        aligned_rate: float = 0.5,
        evidence_ratio: float = 1.6,
        min_features: int = 8,
    ) -> None:
        if str(share) not in ("auto", "shared", "per_camera"):
            raise ValueError(f"align.share must be auto, shared or per_camera, got {share!r}")
        if len(blur) < 1:
            raise ValueError("align.blur needs at least one blur level")
        self.share = str(share)
        self.orthonormal = bool(orthonormal)
        self.estimate_lag = bool(estimate_lag)
        self.max_lag_s, self.lag_step_s = float(max_lag_s), float(lag_step_s)
        self.translation_range_m = float(translation_range_m)
        self.rotation_range = np.deg2rad(float(rotation_range_deg))
        self.blur = [float(b) for b in blur]
        self.edge_keep, self.max_width = float(edge_keep), int(max_width)
        self.margin, self.min_gain, self.min_features = float(margin), float(min_gain), int(min_features)
        self.lag_margin, self.aligned_rate = float(lag_margin), float(aligned_rate)
        self.model_margin, self.evidence_ratio = float(model_margin), float(evidence_ratio)
        self.camera_rotation_range = np.deg2rad(float(camera_rotation_range_deg))

    # ------------------------------------------------------------------ entry point
    def estimate(self, frame: AlignFrame) -> AlignmentEstimate:
        """The calibration (and lag) of one frame; see the module docstring."""
        t0 = time.perf_counter()
        run = _Run(self, frame)
        est = run.solve()
        est.seconds = time.perf_counter() - t0
        for msg in est.warnings:
            warnings.warn(f"alignment of sample {frame.token!r}: {msg}", AlignmentWarning, stacklevel=2)
        return est


class _Levels:
    """``levels[k][c]``: camera c's ``ImageEdges`` at blur level k, each level built on first
    use (a frame left as told needs its fine level only)."""

    def __init__(self, build, n: int) -> None:
        self._build = build
        self._levels: list[list | None] = [None] * n

    def __len__(self) -> int:
        return len(self._levels)

    def __getitem__(self, k: int) -> list:
        k = k % len(self._levels)
        if self._levels[k] is None:
            self._levels[k] = self._build(k)
        return self._levels[k]


class _Run:
    """The state of one frame's estimate."""

    def __init__(self, cfg: EdgeAligner, frame: AlignFrame) -> None:
        self.cfg, self.frame = cfg, frame
        self.C = frame.num_cameras
        self.told = frame.cam2lidar.copy()
        self.warnings: list[str] = []
        H, W = frame.image_size
        f = float(np.mean(frame.pixel_maps[:, 0, 0]))
        self.focal = f
        self.factor = max(1, int(np.ceil(W / cfg.max_width)))
        self.edges = lidar_edges(frame.points)
        step = self.edges.azimuth_step if np.isfinite(self.edges.azimuth_step) else np.deg2rad(0.33)
        self.unit = max(1.0, f * step / _BENCH_STEP_PX)
        self.levels = self._image_levels()
        self.scorer = EdgeScorer(self.edges.points, frame.pixel_maps, (H, W), self.levels)
        self.fine = len(self.levels) - 1

    # ------------------------------------------------------------------ evidence
    def _image_levels(self) -> _Levels:
        cfg, frame = self.cfg, self.frame
        greys: list[np.ndarray | None] = [None] * self.C
        for c in range(self.C):
            name = frame.cam_names[c] if c < len(frame.cam_names) else str(c)
            if not frame.image_valid[c]:
                self.warnings.append(f"{name}: no image (missing); kept the told calibration")
                continue
            img = np.asarray(frame.images[c])
            if not np.all(np.isfinite(img)):
                self.warnings.append(f"{name}: the image has non-finite pixels; they count as black")
            greys[c] = grey(img)

        def build(k: int) -> list:
            b = cfg.blur[k] * self.unit
            return [None if g is None else image_edges(g, b, cfg.edge_keep, self.factor) for g in greys]

        levels = _Levels(build, len(cfg.blur))
        fine = levels[len(cfg.blur) - 1]
        for c in range(self.C):
            if fine[c] is not None and len(fine[c]) == 0:
                name = frame.cam_names[c] if c < len(frame.cam_names) else str(c)
                self.warnings.append(
                    f"{name}: the image has no edges (black, flat or night without contrast); kept the told calibration"
                )
                greys[c] = None
                fine[c] = None
        return levels

    def sigma(self, kind: str) -> float:
        return {"coarse": 4.0, "mid": 1.5, "fine": 1.0}[kind] * self.unit

    def cam_score(self, c: int, T: np.ndarray, level: int | None = None, sigma: str = "fine") -> float:
        level = self.fine if level is None else level
        return float(self.scorer.score_matrices(c, T, level, self.sigma(sigma))[0])

    def total(self, Ts: np.ndarray, cams, level: int | None = None, sigma: str = "fine") -> float:
        return sum(self.cam_score(c, Ts[c], level, sigma) for c in cams)

    # ------------------------------------------------------------------ steps
    def solve(self) -> AlignmentEstimate:
        cfg = self.cfg
        structure = (
            classify_told(self.told)
            if cfg.orthonormal
            else ToldStructure("rigid", self.told[:, :3, :3].copy(), None, 0.0)
        )
        base = self.told.copy()
        base[:, :3, :3] = structure.rotations
        n_in_view = np.array([self.scorer.matches(c, base[c], self.fine)[0] for c in range(self.C)])
        usable = [
            c
            for c in range(self.C)
            if self.levels[self.fine][c] is not None and n_in_view[c] >= cfg.min_features
        ]
        if len(self.edges) < cfg.min_features:
            self.warnings.append(
                f"only {len(self.edges)} LiDAR edge points (the cloud is empty or too sparse); kept the told calibration"
            )
            usable = []
        for c in range(self.C):
            if (
                self.levels[self.fine][c] is not None
                and n_in_view[c] < cfg.min_features
                and len(self.edges) >= cfg.min_features
            ):
                self.warnings.append(
                    f"{self.frame.cam_names[c]}: {n_in_view[c]} LiDAR edge points in view (< {cfg.min_features}); kept the told calibration"
                )
        matched = np.array([self.scorer.matches(c, base[c], self.fine, self.unit) for c in usable])
        matched = matched.reshape(-1, 2)
        base_rate = matched[:, 1].sum() / max(matched[:, 0].sum(), 1)
        # A frame already aligned (by its told calibration or the structural step) is left as is:
        # no search runs, so it costs the evidence only and cannot be made worse.
        search = bool(usable) and base_rate < cfg.aligned_rate
        # The told blocks' structure says which error model holds (docs: "Sensor-level alignment").
        kind = structure.kind
        shared = cfg.share == "shared" or (cfg.share == "auto" and kind in ("shared_entries", "rigid"))
        per_camera = cfg.share == "per_camera" or (cfg.share == "auto" and kind in ("entries", "rigid"))
        lag = 0.0
        if search and cfg.estimate_lag:
            lag, base = self._lag(base, usable)
        current, accepted = base.copy(), np.zeros(self.C, bool)
        if search:
            current, accepted = self._spatial(base, usable, shared, per_camera, structure)
        final = self.told.copy()
        confidence = np.zeros(self.C)
        scores = {"told": np.zeros(self.C), "final": np.zeros(self.C)}
        for c in usable:
            s_told, s_new = self.cam_score(c, self.told[c]), self.cam_score(c, current[c])
            scores["told"][c], scores["final"][c] = s_told, s_new
            if s_new >= s_told:
                final[c] = current[c]
            else:
                accepted[c] = False
            n, m = self.scorer.matches(c, final[c], self.fine, radius=self.unit)
            confidence[c] = (m / max(n, 1)) * min(1.0, m / 20.0)
        not_used = [c for c in range(self.C) if c not in usable]
        accepted[not_used] = False
        correction = np.zeros((self.C, 6))
        correction[usable] = correction_between(base[usable], final[usable]) if usable else correction[usable]
        return AlignmentEstimate(
            cam2lidar=final,
            told=self.told,
            lag_s=float(lag),
            confidence=confidence,
            accepted=accepted,
            correction=correction,
            structure=structure.kind,
            scores={**scores, "base_rate": float(base_rate) if usable else 0.0},
            warnings=self.warnings,
        )

    def _spatial(self, base, cams, shared: bool, per_camera: bool, structure: ToldStructure):
        """The spatial steps: shared, then per camera. When both are asked for, the per-camera
        step alone (from ``base``) is tried too, and the two results compete on the fine score:
        a shared step accepted on per-camera errors is a compromise the per-camera step must
        then undo, and from farther away."""

        def per_cam(start, acc):
            out, acc = start.copy(), acc.copy()
            for c in cams:
                T = self._per_camera(c, out[c])
                if T is not None:
                    out[c], acc[c] = T, True
            return out, acc

        none = np.zeros(self.C, bool)
        current, accepted = base.copy(), none.copy()
        if shared:
            theta = self._shared(base, cams, rotation_free=structure.kind != "shared_entries")
            if theta is not None:
                moved = apply_correction(theta, base[cams])
                # A shared error is seen by every camera: a correction that raises the score of
                # only a few of them fits clutter there, not the rig (the real keyframes).
                gains = [self.cam_score(c, T) > self.cam_score(c, base[c]) for c, T in zip(cams, moved)]
                if sum(gains) >= max(2, int(np.ceil(2 * len(cams) / 3))):
                    current[cams] = moved
                    accepted[cams] = True
        if not per_camera:
            return current, accepted
        after_shared = per_cam(current, accepted)
        if not accepted.any():
            return after_shared
        alone = per_cam(base, none)
        if self.total(alone[0], cams) > self.total(after_shared[0], cams):
            return alone
        return after_shared

    # ------------------------------------------------------------------ lag
    def lag_corrections(self, lags: np.ndarray) -> np.ndarray:
        """(L, C, 4, 4) the left-multipliers that move each camera to ``lag`` seconds before
        its timestamp, by the ego's carried motion."""
        fr = self.frame
        t_cam = fr.cam_dt[None, :]  # (1, C)
        lags = np.asarray(lags, dtype=np.float64)[:, None]
        M_then = interpolate_poses(fr.motion_dt, fr.lidar_motion, t_cam - lags)  # (L, C, 4, 4)
        M_now = interpolate_poses(
            fr.motion_dt, fr.lidar_motion, np.broadcast_to(t_cam, lags.shape[:1] + t_cam.shape[1:])
        )
        return M_then @ np.linalg.inv(M_now)

    def _lag(self, base: np.ndarray, cams) -> tuple[float, np.ndarray]:
        cfg, fr = self.cfg, self.frame
        if len(fr.motion_dt) < 2:
            return 0.0, base
        probe = self.lag_corrections(np.array([cfg.max_lag_s]))[0]
        moved = np.linalg.norm(probe[:, :3, 3], axis=1).max()
        if moved < 0.02:  # the ego stood still: a lag moves nothing, and cannot be seen
            return 0.0, base
        grid = np.arange(0.0, cfg.max_lag_s + 1e-9, cfg.lag_step_s)

        def scores(lags: np.ndarray, level: int, sigma: str) -> np.ndarray:
            L = self.lag_corrections(np.clip(lags, 0.0, cfg.max_lag_s))
            return np.array([self.total(L[k] @ base, cams, level, sigma) for k in range(len(lags))])

        coarse = scores(grid, 0, "coarse")
        best = float(grid[int(np.argmax(coarse))])
        lag, _ = pattern_search(
            lambda x: scores(x[:, 0], self.fine, "mid"),
            np.array([best]),
            np.array([cfg.lag_step_s / 2]),
            1 / 32,
        )
        lag = float(np.clip(lag[0], 0.0, cfg.max_lag_s))
        s0 = scores(np.array([0.0]), self.fine, "fine")[0]
        s1 = scores(np.array([lag]), self.fine, "fine")[0]
        if lag > 0 and s1 > s0 * (1 + cfg.lag_margin) + cfg.min_gain:
            return lag, self.lag_corrections(np.array([lag]))[0] @ base
        return 0.0, base

    # ------------------------------------------------------------------ shared correction
    def _shared_scores(
        self, base: np.ndarray, cams, thetas: np.ndarray, level: int, sigma: str
    ) -> np.ndarray:
        s = self.sigma(sigma)
        return sum(self.scorer.score(c, base[c], thetas, level, s) for c in cams)

    def _shared(self, base: np.ndarray, cams, rotation_free: bool) -> np.ndarray | None:
        cfg = self.cfg
        fn = lambda level, sigma: lambda th: self._shared_scores(base, cams, th, level, sigma)  # noqa: E731
        starts = []
        n = _TRANSLATION_GRID
        g = np.linspace(-cfg.translation_range_m, cfg.translation_range_m, n)
        grid = np.zeros((n**3, 6))
        grid[:, 3:] = np.array(list(itertools.product(g, g, g)))
        vals = fn(0, "coarse")(grid)
        starts += [grid[i] for i in grid_local_maxima(vals, (n, n, n), _STARTS)]
        rot_step = 3.0 * self.unit / self.focal
        if rotation_free and cfg.rotation_range > 0:
            m = int(min(7, np.ceil(cfg.rotation_range / rot_step)))
            r = np.linspace(-cfg.rotation_range, cfg.rotation_range, 2 * m + 1)
            rgrid = np.zeros(((2 * m + 1) ** 3, 6))
            rgrid[:, :3] = np.array(list(itertools.product(r, r, r)))
            rvals = fn(0, "coarse")(rgrid)
            starts += [rgrid[i] for i in grid_local_maxima(rvals, (2 * m + 1,) * 3, _STARTS)]
        rot = (2.0 * self.unit / self.focal) if rotation_free else 0.0
        best_theta, best = None, -np.inf
        for th in starts:
            th, _ = pattern_search(fn(0, "coarse"), th, np.array([rot] * 3 + [0.08] * 3), 1 / 8)
            th = self._local_grid(fn(self.fine, "mid"), th, 0.1)
            th, s = pattern_search(fn(self.fine, "mid"), th, np.array([rot / 4] * 3 + [0.02] * 3), 1 / 8)
            if s > best:
                best_theta, best = th, s
        zero = fn(self.fine, "fine")(np.zeros((1, 6)))[0]
        new = fn(self.fine, "fine")(best_theta[None])[0]
        if new > zero * (1 + cfg.margin) + cfg.min_gain:
            return best_theta
        return None

    @staticmethod
    def _local_grid(fn, theta: np.ndarray, half: float, n: int = 5) -> np.ndarray:
        """The best of a (n x n x n) translation grid of half-width ``half`` around ``theta``."""
        g = np.linspace(-half, half, n)
        cand = np.repeat(theta[None], n**3, 0)
        cand[:, 3:] += np.array(list(itertools.product(g, g, g)))
        return cand[int(np.argmax(fn(cand)))]

    # ------------------------------------------------------------------ per camera
    def _per_camera(self, c: int, T: np.ndarray) -> np.ndarray | None:
        """One camera's correction of ``T``: a rotation first (a small grid, then compass
        searches from its best local maxima), then rotation and translation together from
        there; the six-parameter fit is kept only if it beats the rotation alone by
        ``model_margin``, since on one camera's evidence a translation can mimic a rotation
        (``docs/methods.md``). Accepted over the told ``T`` only by the margin."""
        cfg = self.cfg
        fn = lambda level, sigma: lambda th: self.scorer.score(c, T, th, level, self.sigma(sigma))  # noqa: E731
        rot = 2.0 * self.unit / self.focal
        n = _CAMERA_ROTATION_GRID
        g = np.linspace(-cfg.camera_rotation_range, cfg.camera_rotation_range, n)
        grid = np.zeros((n**3, 6))
        grid[:, :3] = np.array(list(itertools.product(g, g, g)))
        starts = [np.zeros(6)] + [
            grid[i] for i in grid_local_maxima(fn(0, "coarse")(grid), (n, n, n), _STARTS)
        ]
        rotation_only = np.array([2 * rot] * 3 + [0.0] * 3)
        best_rot, best_rot_score = np.zeros(6), -np.inf
        for th in starts:
            th, _ = pattern_search(fn(0, "coarse"), th, rotation_only, 1 / 4)
            th, s = pattern_search(fn(self.fine, "mid"), th, rotation_only / 4, 1 / 8)
            if s > best_rot_score:
                best_rot, best_rot_score = th, s
        # Rotation and translation together, from the rotation fit and from the told calibration.
        full, full_score = pattern_search(
            fn(self.fine, "mid"), best_rot, np.array([rot / 2] * 3 + [0.012] * 3), 1 / 8
        )
        th, _ = pattern_search(fn(0, "coarse"), np.zeros(6), np.array([2 * rot] * 3 + [0.05] * 3), 1 / 4)
        th, s = pattern_search(fn(self.fine, "mid"), th, np.array([rot / 2] * 3 + [0.012] * 3), 1 / 8)
        if s > full_score:
            full, full_score = th, s
        if not full_score > best_rot_score * (1 + cfg.model_margin) + cfg.min_gain / 2:
            full = best_rot
        zero = fn(self.fine, "fine")(np.zeros((1, 6)))[0]
        new = fn(self.fine, "fine")(full[None])[0]
        if new > zero * (1 + cfg.margin) + cfg.min_gain:
            out = apply_correction(full, T)
            if self.evidence(c, out) >= cfg.evidence_ratio:
                return out
        return None

    def evidence(self, c: int, T: np.ndarray) -> float:
        """How far camera c's match rate at ``T`` stands above chance: the rate divided by the
        mean rate at four decoys, ``T`` turned by ``_DECOY_DEG`` about the camera's two image
        axes both ways (where no alignment is). About 2.4 at the true calibration of a bench
        frame; 1.2 on the real nuScenes keyframes, whose images have edges everywhere."""
        n, m = self.scorer.matches(c, T, self.fine, self.unit)
        rate = m / max(n, 1)
        R = T[:3, :3]
        chance = []
        for axis in (R[:, 0], R[:, 1], -R[:, 0], -R[:, 1]):
            theta = np.r_[np.deg2rad(_DECOY_DEG) * axis, 0.0, 0.0, 0.0]
            n2, m2 = self.scorer.matches(c, apply_correction(theta, T), self.fine, self.unit)
            chance.append(m2 / max(n2, 1))
        return rate / max(float(np.mean(chance)), 1e-3)
