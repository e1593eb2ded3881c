"""``align=contrastive``: a learned score of candidate calibrations, trained with InfoNCE.

ContrastAlign's idea moved to where the error lives: instead of matching LiDAR and camera
*instances* in BEV, a candidate calibration of one camera is scored by how well the features of
the frame's LiDAR points agree with the image features where that calibration projects them:

    s(T) = mean over points p in view of  cos(g(p), F(pi(T, p)))

over the points at LiDAR range or intensity steps and a tenth of the others
(``select_points``). ``g`` (``PointEncoder``) embeds each point's own LiDAR evidence (range,
intensity, the range and intensity steps to its ring and beam neighbours, ``point_features``)
and ``F``
(``ImageEncoder``) the image, both into a common D-dim unit space; ``F`` is sampled bilinearly
at the projection ``pi(T, p)`` (``scorer.py``'s: ``x = R^-1 (p - t)``, pixels ``K x``).

**Training** (``engine/align_train.py``, ``tools/train_align.py``) is self-supervised, as in
LCCNet: the synthetic world is rendered with its calibration, so the truth is known by
construction. Per camera the candidates are the truth (the positive) and corrections of it drawn
from the benchmark's noise families (``data/misalign.py``) and at smaller scales (the negatives);
the loss is InfoNCE over the candidates' scores divided by ``temperature`` (``info_nce``).

**Inference** (``ContrastiveAligner.estimate``) never reads the truth (an ``AlignFrame`` has
none). Per frame:

1. **Structure** (``structure.classify_told``): a shared ``entries`` error (``graphbev_code``)
   gives the rotations exactly, a per-camera one (``dong2023``) the nearest rotations.
2. **Shared translation**, where step 1 proved a shared error: a grid over the translation
   (``translation_range_m``) on the cameras' summed scores, then compass searches
   (``search.py``) from its best local maxima.
3. **Per camera** otherwise: a rotation grid (``camera_rotation_range_deg``), compass searches
   in rotation from its best local maxima, then in rotation and translation together.
4. **Acceptance**: a camera takes its estimate only where its score beats the told
   calibration's by ``margin`` (mean cosine); elsewhere it keeps the told calibration with
   confidence 0. A correct calibration is therefore left alone unless the learned score is
   wrong by more than the margin.

Cameras without evidence (no image, a black, flat or NaN image, fewer than ``min_points`` LiDAR
points in view) and an empty cloud keep the told calibration with confidence 0 and an
``AlignmentWarning``. The camera time offset is not estimated (``lag_s`` is 0; ``align=edges``
estimates it).
"""

from __future__ import annotations

import itertools
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from contrastalign.geometry.transforms import so3_exp
from contrastalign.models.align.edges import AlignmentWarning
from contrastalign.models.align.features import grey
from contrastalign.models.align.params import apply_correction, correction_between
from contrastalign.models.align.search import grid_local_maxima, pattern_search
from contrastalign.models.align.stage import EstimatorStage
from contrastalign.models.align.structure import classify_told
from contrastalign.models.align.types import AlignFrame, AlignmentEstimate

__all__ = [
    "NUM_POINT_FEATURES",
    "point_features",
    "select_points",
    "ImageEncoder",
    "PointEncoder",
    "ContrastiveScorer",
    "info_nce",
    "AlignWeightsError",
    "load_scorer",
    "ContrastiveAligner",
    "ContrastiveAlign",
    "TRAIN_COMMAND",
]

# How the weights file is made (the error of a missing or broken file says so).
TRAIN_COMMAND = "OMP_NUM_THREADS=1 .venv/bin/python tools/train_align.py --out {path}"

NUM_POINT_FEATURES = 13
# Points nearer than this to the LiDAR (the ego's own body) carry no scene evidence.
_MIN_RANGE_M = 1.0
# Points behind this depth (m) are not scored (scorer.MIN_DEPTH_M's role).
_MIN_DEPTH_M = 0.5
# A grey image whose standard deviation is below this (grey levels) has no structure to match.
_FLAT_STD = 1.0
# ``select_points``: the range and intensity steps that make a point an edge, and the share of
# the other points kept as context.
_EDGE_JUMP = 0.05
_EDGE_INTENSITY = 0.1
_CONTEXT_SHARE = 0.1
# Local maxima of a grid refined by compass searches.
_STARTS = 3
_ROTATION_GRID = 7
_TRANSLATION_GRID = 7
# Points per camera scored on those grids (the compass searches score them all).
_GRID_POINTS = 800


# ---------------------------------------------------------------------------- LiDAR features
def point_features(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-point LiDAR evidence, computed from the sweep alone (no calibration).

    Args:
        points: (N, >=5) ``(x, y, z, intensity, ring, ...)``, LiDAR frame, one sweep.

    Returns:
        ``(xyz, feats)``: (M, 3) float64 the kept points (finite, beyond 1 m) and (M, 13) float32
        their features: log range; intensity; the signed relative range step
        ``clip((r_n - r) / r, -1, 1)`` to the azimuth neighbour on each side and to the nearest
        return of the beam above and below (positive: the neighbour is farther, the point is on
        a silhouette's near side); the intensity step to each azimuth neighbour; four flags for
        a missing neighbour (no return: sky, dropout or the image border of the sweep); height.
    """
    pts = np.asarray(points, dtype=np.float64)
    empty = np.zeros((0, 3)), np.zeros((0, NUM_POINT_FEATURES), np.float32)
    if pts.ndim != 2 or pts.shape[1] < 5 or len(pts) == 0:
        return empty
    pts = pts[np.isfinite(pts[:, :5]).all(1)]
    r = np.linalg.norm(pts[:, :3], axis=1)
    pts, r = pts[r > _MIN_RANGE_M], r[r > _MIN_RANGE_M]
    if len(pts) == 0:
        return empty
    ring = np.round(pts[:, 4]).astype(np.int64)
    az = np.arctan2(pts[:, 1], pts[:, 0])
    order = np.lexsort((az, ring))
    pts, r, ring, az = pts[order], r[order], ring[order], az[order]
    inten = pts[:, 3]
    elev = np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))
    n = len(pts)
    d = np.diff(az)
    same = ring[1:] == ring[:-1]
    positive = d[same & (d > 0)]
    step = float(np.median(positive)) if len(positive) >= 3 else np.nan
    adj = same & (np.round(d / step) == 1) if np.isfinite(step) else np.zeros(n - 1, bool)
    has_prev = np.r_[False, adj]
    has_next = np.r_[adj, False]
    idx = np.arange(n)
    prev = np.where(has_prev, idx - 1, idx)
    nxt = np.where(has_next, np.minimum(idx + 1, n - 1), idx)

    def jump(other: np.ndarray, ok: np.ndarray) -> np.ndarray:
        return np.where(ok, np.clip((r[other] - r) / r, -1.0, 1.0), 0.0)

    # The nearest return of each adjacent beam (ring +- 1), assigned above / below by elevation.
    above, below = idx.copy(), idx.copy()
    has_above, has_below = np.zeros(n, bool), np.zeros(n, bool)
    tol = 1.5 * step if np.isfinite(step) else 0.0
    bounds = {int(k): (int(a), int(b)) for k, a, b in _ring_slices(ring)}
    for k, (a, b) in bounds.items():
        for other in (k - 1, k + 1):
            if other not in bounds:
                continue
            oa, ob = bounds[other]
            oaz = az[oa:ob]
            j = (
                np.clip(np.searchsorted(oaz, az[a:b]), 1, len(oaz) - 1)
                if len(oaz) > 1
                else np.zeros(b - a, int)
            )
            cand = np.stack([j - 1, j], 1) if len(oaz) > 1 else j[:, None]
            dist = np.abs(oaz[cand] - az[a:b, None])
            pick = cand[np.arange(b - a), dist.argmin(1)] + oa
            ok = dist.min(1) <= tol
            up = elev[pick] > elev[a:b]
            for sel, tgt, flag in ((up, above, has_above), (~up, below, has_below)):
                m = ok & sel & ~flag[a:b]
                tgt[a:b][m] = pick[m]
                flag[a:b] |= m
    feats = np.stack(
        [
            np.log(r) - 2.5,
            inten / 128.0 - 0.5,
            jump(prev, has_prev),
            jump(nxt, has_next),
            jump(above, has_above),
            jump(below, has_below),
            np.where(has_prev, (inten[prev] - inten) / 128.0, 0.0),
            np.where(has_next, (inten[nxt] - inten) / 128.0, 0.0),
            ~has_prev,
            ~has_next,
            ~has_above,
            ~has_below,
            pts[:, 2] / 2.0,
        ],
        1,
    ).astype(np.float32)
    return pts[:, :3], feats


def select_points(feats: np.ndarray) -> np.ndarray:
    """(M,) bool: the points a score averages over, from their ``point_features`` (M, 13).

    Every point at a range step to an azimuth neighbour (relative, over ``_EDGE_JUMP``) or an
    intensity step (over ``_EDGE_INTENSITY`` of 128 levels), where the image has its edges, and
    a fixed random ``_CONTEXT_SHARE`` of the rest (the ground and walls, whose texture says
    less): on the bench frames about 11 % of the points are edges. The draw is seeded by the
    point count, so a frame always selects the same points."""
    f = np.asarray(feats)
    edge = (np.abs(f[:, 2:4]).max(1, initial=0.0) > _EDGE_JUMP) | (
        np.abs(f[:, 6:8]).max(1, initial=0.0) > _EDGE_INTENSITY
    )
    context = np.random.default_rng(len(f)).uniform(size=len(f)) < _CONTEXT_SHARE
    return edge | context


def _ring_slices(ring: np.ndarray):
    """(ring, start, stop) of each run of equal values of a sorted ring array."""
    if len(ring) == 0:
        return []
    cut = np.flatnonzero(np.diff(ring)) + 1
    starts = np.r_[0, cut]
    stops = np.r_[cut, len(ring)]
    return list(zip(ring[starts], starts, stops))


# ---------------------------------------------------------------------------- encoders
class ImageEncoder(nn.Module):
    """Grey image -> unit feature map at full resolution.

    (B, 1, H, W) grey, standardised per image -> (B, D, H, W), unit norm over D. A full-resolution
    stem (``c1`` channels), a half-resolution trunk with dilations 1, 2, 4 (``c2`` channels; a
    receptive field of about 30 px, so a feature can say how far an edge is), upsampled and
    joined with the stem for sub-pixel detail by a 1 x 1 head."""

    def __init__(self, embed_dim: int = 16, channels: int = 32) -> None:
        super().__init__()
        c1, c2 = max(channels // 2, 4), channels
        self.stem = nn.Sequential(nn.Conv2d(1, c1, 3, padding=1), nn.ReLU(inplace=True))
        self.trunk = nn.Sequential(
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c2, c2, 3, padding=2, dilation=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(c2, c2, 3, padding=4, dilation=4),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Conv2d(c1 + c2, embed_dim, 1)

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        mean = g.mean((-2, -1), keepdim=True)
        std = g.std((-2, -1), keepdim=True).clamp_min(1.0)
        x = self.stem((g - mean) / std)
        y = F.interpolate(self.trunk(x), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return F.normalize(self.head(torch.cat([x, y], 1)), dim=1)


class PointEncoder(nn.Module):
    """(P, 13) ``point_features`` -> (P, D) unit embeddings (an MLP)."""

    def __init__(self, embed_dim: int = 16, hidden: int = 64) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(NUM_POINT_FEATURES, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, embed_dim),
        )

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.mlp(f), dim=-1)


class ContrastiveScorer(nn.Module):
    """The two encoders and the candidate score.

    Args:
        embed_dim: D, the common feature space.
        image_channels: the image encoder's trunk width.
        point_hidden: the point MLP's hidden width.
    """

    def __init__(self, embed_dim: int = 16, image_channels: int = 32, point_hidden: int = 64) -> None:
        super().__init__()
        self.arch = {"embed_dim": embed_dim, "image_channels": image_channels, "point_hidden": point_hidden}
        self.image = ImageEncoder(embed_dim, image_channels)
        self.point = PointEncoder(embed_dim, point_hidden)

    @staticmethod
    def score(
        fmap: torch.Tensor,
        pfeat: torch.Tensor,
        points: torch.Tensor,
        A: torch.Tensor,
        t: torch.Tensor,
        K: torch.Tensor,
    ) -> torch.Tensor:
        """Mean cosine of K candidates of one camera.

        Args:
            fmap: (D, h, w) unit image features; pixel (u, v) of the image (integer coordinates
                at pixel centres) is at ``((u + 0.5) * w / W - 0.5, ...)`` of the map, with
                ``K``'s image (W, H) = the map's size times ``W / w`` (equal when not downsampled).
            pfeat: (P, D) unit point embeddings; points: (P, 3) LiDAR frame.
            A: (K, 3, 3) the inverse rotation blocks ``R^-1``; t: (K, 3) the camera centres.
            K: (3, 3) camera -> pixels of the map (the pixel map, scaled to the map).
        Returns:
            (K,) the mean over the points in view (0 where none is).
        """
        D, h, w = fmap.shape
        KA = K @ A  # (K, 3, 3)
        x = torch.einsum("kij,pj->kpi", KA, points) - (KA @ t[..., None])[..., 0][:, None]  # (K, P, 3)
        z = x[..., 2]
        zs = torch.where(z > _MIN_DEPTH_M, z, torch.ones_like(z))
        u, v = x[..., 0] / zs, x[..., 1] / zs
        inside = (z > _MIN_DEPTH_M) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
        grid = torch.stack([(u + 0.5) / w * 2 - 1, (v + 0.5) / h * 2 - 1], -1)  # align_corners=False
        grid = torch.where(inside[..., None], grid, torch.zeros_like(grid))
        sampled = F.grid_sample(fmap[None], grid[None], mode="bilinear", align_corners=False)[0]  # (D, K, P)
        # Bilinear weights mix unit vectors into shorter ones: divide by the sampled length.
        norm = (sampled * sampled).sum(0).clamp_min(1e-12).sqrt()
        cos = torch.einsum("dkp,pd->kp", sampled, pfeat) / norm
        m = inside.to(cos.dtype)
        return (cos * m).sum(1) / m.sum(1).clamp_min(1.0)


def info_nce(scores: torch.Tensor, temperature: float, positive: int = 0) -> torch.Tensor:
    """InfoNCE over candidates: ``-log softmax(scores / temperature)[positive]``, averaged.

    scores: (B, K) one row of candidate scores per camera; ``positive`` the true candidate's
    column (the same in every row)."""
    target = torch.full((scores.shape[0],), positive, dtype=torch.long, device=scores.device)
    return F.cross_entropy(scores / temperature, target)


# ---------------------------------------------------------------------------- weights
class AlignWeightsError(RuntimeError):
    """The weights file of ``align=contrastive`` is missing, unreadable or of another model."""


def load_scorer(path: str | Path, arch: dict | None = None) -> tuple[ContrastiveScorer, dict]:
    """The trained scorer of a weights file (``torch.load(weights_only=True)``) and the file's
    record (``arch``, ``train``: how it was trained). ``arch``, if given, must match the file's."""
    path = Path(path)
    how = f"train them with `{TRAIN_COMMAND.format(path=path)}` or set align.weights to a trained file"
    if not path.is_file():
        raise AlignWeightsError(
            f"align=contrastive needs trained weights at {path}, and there is no file there; {how}"
        )
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        stored = dict(blob["arch"])
        state = blob["state_dict"]
    except Exception as e:  # a truncated zip, a pickle of objects, a dict without our keys
        # The first sentence only: torch's own advice (to turn the safe loading off) is not ours to give.
        why = str(e).strip().split("\n")[0].split(". ")[0]
        raise AlignWeightsError(
            f"{path} is not an align=contrastive weights file ({type(e).__name__}: {why}); {how}"
        ) from e
    if arch is not None:
        diff = {k: (v, stored.get(k)) for k, v in arch.items() if stored.get(k) != v}
        if diff:
            raise AlignWeightsError(
                f"{path} was trained with {stored}, the config asks for {dict(arch)} "
                f"(differs in {sorted(diff)}); set align.* to the file's values or {how}"
            )
    scorer = ContrastiveScorer(**{k: int(v) for k, v in stored.items()})
    try:
        scorer.load_state_dict(state)
    except RuntimeError as e:
        raise AlignWeightsError(f"{path}: the weights do not fit the model ({e}); {how}") from e
    return scorer.eval(), {k: v for k, v in blob.items() if k != "state_dict"}


# ---------------------------------------------------------------------------- the estimator
class ContrastiveAligner:
    """The learned estimator; its constructor arguments are the ``align=contrastive`` config.

    Args:
        weights: the trained weights file (``tools/train_align.py`` writes it); relative paths
            are read from the working directory.
        embed_dim, image_channels, point_hidden: the scorer's sizes (the weights file's must
            match; ``tools/train_align.py`` trains with these).
        temperature: InfoNCE's temperature in training; at inference the confidence of an
            accepted camera is ``sigmoid((s_final - s_told) / temperature)``, the two-way
            softmax of the trained score. ContrastAlign's InfoNCE default (0.1).
        margin: a camera's estimate is accepted where its mean cosine beats the told
            calibration's by this much (set from clean vs perturbed training frames:
            ``results/align_contrastive/README.md``).
        camera_rotation_range_deg: half-width of each camera's rotation grid (``dong2023`` s3
            leaves about 0.5 degrees per axis after the structural step; 3 sigma).
        translation_range_m: half-width of the shared translation grid (``graphbev_code``: a
            0.2 m std per axis).
        max_points: LiDAR points scored per camera (a fixed random subset beyond it).
        min_points: LiDAR points a camera needs in view to be estimated.
        max_width: images wider than this are area-downsampled by an integer factor first.
        seed: the seed of the point subsets.
    """

    def __init__(
        self,
        weights: str = "results/align_contrastive/contrastive.pt",
        embed_dim: int = 16,
        image_channels: int = 32,
        point_hidden: int = 64,
        temperature: float = 0.1,
        margin: float = 0.08,
        camera_rotation_range_deg: float = 1.5,
        translation_range_m: float = 0.6,
        max_points: int = 1500,
        min_points: int = 30,
        max_width: int = 800,
        seed: int = 0,
    ) -> None:
        self.arch = {"embed_dim": embed_dim, "image_channels": image_channels, "point_hidden": point_hidden}
        self.weights = str(weights)
        self.scorer, self.record = load_scorer(self.weights, self.arch)
        self.temperature, self.margin = float(temperature), float(margin)
        self.rotation_range = np.deg2rad(float(camera_rotation_range_deg))
        self.translation_range_m = float(translation_range_m)
        self.max_points, self.min_points = int(max_points), int(min_points)
        self.max_width, self.seed = int(max_width), int(seed)

    def estimate(self, frame: AlignFrame) -> AlignmentEstimate:
        """The calibration of one frame; see the module docstring."""
        t0 = time.perf_counter()
        with torch.no_grad():
            est = _Run(self, frame).solve()
        est.seconds = time.perf_counter() - t0
        for msg in est.warnings:
            warnings.warn(f"alignment of sample {frame.token!r}: {msg}", AlignmentWarning, stacklevel=2)
        return est


class _Run:
    """One frame's estimate: the evidence per camera and the searches over it."""

    def __init__(self, cfg: ContrastiveAligner, frame: AlignFrame) -> None:
        self.cfg, self.frame = cfg, frame
        self.C = frame.num_cameras
        self.told = frame.cam2lidar.copy()
        self.warnings: list[str] = []
        H, W = frame.image_size
        self.factor = max(1, int(np.ceil(W / cfg.max_width)))
        xyz, feats = point_features(frame.points)
        keep = select_points(feats)
        xyz, feats = xyz[keep], feats[keep]
        self.xyz = torch.from_numpy(xyz).float()
        self.pfeat = cfg.scorer.point(torch.from_numpy(feats)) if len(xyz) else torch.zeros(0, 1)
        self.maps: list[torch.Tensor | None] = [None] * self.C
        self.K = [None] * self.C
        self.points: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * self.C
        greys = {}
        for c in range(self.C):
            name = self.name(c)
            if not frame.image_valid[c]:
                self.warnings.append(f"{name}: no image (missing); kept the told calibration")
                continue
            img = np.asarray(frame.images[c])
            if not np.all(np.isfinite(img)):
                self.warnings.append(f"{name}: the image has non-finite pixels; they count as black")
            g = grey(img)
            if float(g.std()) < _FLAT_STD:
                self.warnings.append(f"{name}: the image is black or flat; kept the told calibration")
                continue
            f = self.factor
            if f > 1:
                h, w = H // f, W // f
                g = g[: h * f, : w * f].reshape(h, f, w, f).mean((1, 3))
            greys[c] = g
        if greys:
            cams = sorted(greys)
            batch = torch.from_numpy(np.stack([greys[c] for c in cams])[:, None]).float()
            fmaps = cfg.scorer.image(batch)
            for k, c in enumerate(cams):
                self.maps[c] = fmaps[k]
                S = np.diag([1.0 / self.factor, 1.0 / self.factor, 1.0])
                # (u + 0.5) / f - 0.5 is the downsampled pixel of image pixel u.
                S[:2, 2] = 0.5 / self.factor - 0.5
                self.K[c] = torch.from_numpy(S @ frame.pixel_maps[c]).float()

    def name(self, c: int) -> str:
        return self.frame.cam_names[c] if c < len(self.frame.cam_names) else str(c)

    def _view(self, c: int, T: np.ndarray) -> None:
        """Camera c's scored points: those in view of ``T`` widened by half an image."""
        fmap = self.maps[c]
        A = torch.from_numpy(np.linalg.inv(T[:3, :3])).float()
        x = (self.xyz - torch.from_numpy(T[:3, 3]).float()) @ A.T @ self.K[c].T
        z = x[:, 2]
        _, h, w = fmap.shape
        u, v = x[:, 0] / z.clamp_min(1e-6), x[:, 1] / z.clamp_min(1e-6)
        m = (z > _MIN_DEPTH_M) & (u > -0.5 * w) & (u < 1.5 * w) & (v > -0.5 * h) & (v < 1.5 * h)
        idx = torch.nonzero(m)[:, 0]
        g = torch.Generator().manual_seed(self.cfg.seed + c)
        # A random order, so that the first ``_GRID_POINTS`` are a fair subset for the grids.
        idx = idx[torch.randperm(len(idx), generator=g)[: self.cfg.max_points]]
        inside = (m & (u >= 0) & (u < w) & (v >= 0) & (v < h)).sum()
        self.points[c] = (self.xyz[idx], self.pfeat[idx])
        self.in_view[c] = int(inside)

    def scores(self, c: int, base: np.ndarray, thetas: np.ndarray, coarse: bool = False) -> np.ndarray:
        """(K,) scores of camera c at corrections ``thetas`` (K, 6) of ``base`` (4, 4); ``coarse``
        on the first ``_GRID_POINTS`` points only (the wide grids)."""
        thetas = np.atleast_2d(thetas)
        A = np.linalg.inv(so3_exp(thetas[:, :3]) @ base[:3, :3])
        t = base[:3, 3][None] + thetas[:, 3:6]
        pts, pf = self.points[c]
        if coarse:
            pts, pf = pts[:_GRID_POINTS], pf[:_GRID_POINTS]
        s = ContrastiveScorer.score(
            self.maps[c], pf, pts, torch.from_numpy(A).float(), torch.from_numpy(t).float(), self.K[c]
        )
        return s.double().numpy()

    def score_matrix(self, c: int, T: np.ndarray) -> float:
        """The score of camera c at calibration ``T`` (4, 4), any 3x3 block."""
        pts, pf = self.points[c]
        A = torch.from_numpy(np.linalg.inv(T[:3, :3])[None]).float()
        t = torch.from_numpy(T[:3, 3][None]).float()
        return float(ContrastiveScorer.score(self.maps[c], pf, pts, A, t, self.K[c])[0])

    # ------------------------------------------------------------------ steps
    def solve(self) -> AlignmentEstimate:
        cfg = self.cfg
        structure = classify_told(self.told)
        base = self.told.copy()
        base[:, :3, :3] = structure.rotations
        self.in_view = np.zeros(self.C, int)
        usable = []
        if len(self.xyz) < cfg.min_points:
            self.warnings.append(
                f"only {len(self.xyz)} usable LiDAR points (the cloud is empty or too sparse); kept the told calibration"
            )
        else:
            for c in range(self.C):
                if self.maps[c] is None:
                    continue
                self._view(c, base[c])
                if self.in_view[c] < cfg.min_points:
                    self.warnings.append(
                        f"{self.name(c)}: {self.in_view[c]} LiDAR points in view (< {cfg.min_points}); kept the told calibration"
                    )
                else:
                    usable.append(c)
        current = base.copy()
        if usable and structure.kind == "shared_entries":
            theta = self._shared_translation(base, usable)
            current[usable] = apply_correction(theta, base[usable])
        elif usable:
            for c in usable:
                current[c] = apply_correction(self._per_camera(c, base[c]), base[c])
        final, confidence = self.told.copy(), np.zeros(self.C)
        accepted = np.zeros(self.C, bool)
        scores = {"told": np.zeros(self.C), "final": np.zeros(self.C)}
        for c in usable:
            s_told, s_new = self.score_matrix(c, self.told[c]), self.score_matrix(c, current[c])
            scores["told"][c] = s_told
            if s_new > s_told + cfg.margin:
                final[c], accepted[c] = current[c], True
                confidence[c] = 1.0 / (1.0 + np.exp(-(s_new - s_told) / cfg.temperature))
            scores["final"][c] = s_new if accepted[c] else s_told
        correction = np.zeros((self.C, 6))
        if usable:
            correction[usable] = correction_between(base[usable], final[usable])
        return AlignmentEstimate(
            cam2lidar=final,
            told=self.told,
            lag_s=0.0,
            confidence=confidence,
            accepted=accepted,
            correction=correction,
            structure=structure.kind,
            scores=scores,
            warnings=self.warnings,
        )

    def _shared_translation(self, base: np.ndarray, cams) -> np.ndarray:
        """One translation for every camera (the rotations are the structure's)."""
        fn = lambda th: sum(self.scores(c, base[c], th) for c in cams)  # noqa: E731
        n, r = _TRANSLATION_GRID, self.cfg.translation_range_m
        g = np.linspace(-r, r, n)
        grid = np.zeros((n**3, 6))
        grid[:, 3:] = np.array(list(itertools.product(g, g, g)))
        vals = sum(self.scores(c, base[c], grid, coarse=True) for c in cams)
        starts = [np.zeros(6)] + [grid[i] for i in grid_local_maxima(vals, (n, n, n), _STARTS)]
        best, best_s = np.zeros(6), -np.inf
        step = np.array([0.0] * 3 + [r / (n - 1)] * 3)
        for th in starts:
            th, s = pattern_search(fn, th, step, 1 / 32)
            if s > best_s:
                best, best_s = th, s
        return best

    def _per_camera(self, c: int, T: np.ndarray) -> np.ndarray:
        """Camera c's correction of ``T``: a rotation grid, compass searches in rotation from
        its best local maxima and from zero, then rotation and translation together from the
        best rotation and from zero; the best score wins."""
        fn = lambda th: self.scores(c, T, th)  # noqa: E731
        n, r = _ROTATION_GRID, self.cfg.rotation_range
        g = np.linspace(-r, r, n)
        grid = np.zeros((n**3, 6))
        grid[:, :3] = np.array(list(itertools.product(g, g, g)))
        vals = self.scores(c, T, grid, coarse=True)
        starts = [np.zeros(6)] + [grid[i] for i in grid_local_maxima(vals, (n, n, n), _STARTS)]
        rot_step = np.array([r / (n - 1)] * 3 + [0.0] * 3)
        best, best_s = np.zeros(6), -np.inf
        for th in starts:
            th, s = pattern_search(fn, th, rot_step, 1 / 32)
            if s > best_s:
                best, best_s = th, s
        full_step = np.array([r / (n - 1) / 2] * 3 + [0.04] * 3)
        for th in (best, np.zeros(6)):
            th, s = pattern_search(fn, th, full_step, 1 / 32)
            if s > best_s:
                best, best_s = th, s
        return best


class ContrastiveAlign(EstimatorStage):
    """``align=contrastive``: ``ContrastiveAligner`` on every sample (CPU, whatever the device).

    The scorer is not a submodule: its weights live in their own file (``align.weights``),
    not in the detector's checkpoints.

    Args:
        run_in_training: also align the training batches.
        **kwargs: ``ContrastiveAligner``'s arguments (the ``align.*`` config keys).
    """

    aligner_class = ContrastiveAligner
