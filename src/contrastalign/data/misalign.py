"""Misalignment corruptions: what the model is *told* is corrupted, never the world.

Spatial misalignment perturbs ``cam2lidar`` (the images were rendered/captured with the true
calibration); everything the model derives from it (LSS geometry, LiDAR-to-image projection)
inherits the error. Temporal misalignment hands the model one modality captured ``lag`` seconds
earlier, with the current calibration and ground truth.

Presets (numbers in ``docs/evaluation.md``, from Dong et al. CVPR 2023, thu-ml/3D_Corruptions_AD,
and the GraphBEV / ContrastAlign evaluation code):

- ``dong2023`` severity s = 1..5: translation noise std ``[0.02, 0.04, 0.06, 0.08, 0.10][s-1] * 2``
  m per axis; rotation noise std ``[0.002, 0.004, 0.006, 0.008, 0.010][s-1] * 2`` added to each
  of the 9 rotation entries (``rotation_mode="entries"``, as the benchmark code does) or, with
  ``rotation_mode="rigid"``, a rotation vector with that std (radians) per axis. One draw per
  camera.
- ``graphbev_code``: severity 5 with the rotation std typo'd to ``0.10 * 2 = 0.2`` (10x), one draw
  shared by all 6 cameras, as that code applies it to ``camera2lidar``.
- ``continuous``: a rigid rotation of exactly ``rot_deg`` degrees about a random axis and a
  translation of exactly ``trans_m`` metres in a random direction, per camera (for curves).
- temporal severity s = 1..5: lag ``[2, 4, 6, 8, 10][s-1]`` LiDAR sweeps at 20 Hz = 0.1 .. 0.5 s,
  ``modality="camera"`` (images from ``t - lag``) or ``"lidar"`` (the point cloud from ``t - lag``).

Draws are seeded by ``(noise seed, sample token, camera)``, so every model sees the same
corruption of the same sample, whatever the order or the worker.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

import numpy as np

from contrastalign.data.sample import Sample
from contrastalign.data.source import SampleSource

__all__ = [
    "NoiseSetting",
    "parse_noise",
    "noise_from_config",
    "spatial_noise_std",
    "perturb_cam2lidar",
    "Corrupt",
    "RandomMisalign",
    "DONG2023_TRANS",
    "DONG2023_ROT",
    "TEMPORAL_SWEEPS",
    "SWEEP_HZ",
    "projected_displacement",
    "calibration_displacement",
    "camera_displacements",
    "camera_counterparts",
    "TRAIN_MISALIGN_MODES",
]

# Dong et al. 2023 (3D_Corruptions_AD), spatial_alignment_noise: per-severity stds before the x2.
DONG2023_TRANS = (0.02, 0.04, 0.06, 0.08, 0.10)
DONG2023_ROT = (0.002, 0.004, 0.006, 0.008, 0.010)
# The GraphBEV / ContrastAlign evaluation code's severity-5 rotation entry (a typo of 0.010).
GRAPHBEV_CODE_ROT = 0.10
# Temporal: frame lag in LiDAR sweeps per severity, at 20 Hz.
TEMPORAL_SWEEPS = (2, 4, 6, 8, 10)
SWEEP_HZ = 20.0

KINDS = ("clean", "spatial", "temporal")
SPATIAL_PRESETS = ("dong2023", "graphbev_code", "continuous")


@dataclass(frozen=True)
class NoiseSetting:
    """One evaluation-time corruption.

    kind: ``clean`` | ``spatial`` | ``temporal``.
    preset: spatial preset (``dong2023`` | ``graphbev_code`` | ``continuous``).
    severity: 1..5 for ``dong2023`` and temporal; ignored otherwise.
    rot_deg, trans_m: magnitudes for ``continuous``.
    rotation_mode: ``entries`` (additive Gaussian on the 9 rotation entries, the benchmark's) or
        ``rigid`` (rotation vector), for ``dong2023`` and ``graphbev_code``.
    modality: temporal: which sensor lags (``camera`` | ``lidar``).
    lag_s: temporal lag in seconds; None = from the severity.
    seed: base seed of the draws.
    """

    kind: str = "clean"
    preset: str = "dong2023"
    severity: int = 1
    rot_deg: float = 0.0
    trans_m: float = 0.0
    rotation_mode: str = "entries"
    modality: str = "camera"
    lag_s: float | None = None
    seed: int = 0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"noise kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "spatial" and self.preset not in SPATIAL_PRESETS:
            raise ValueError(f"spatial noise preset must be one of {SPATIAL_PRESETS}, got {self.preset!r}")
        needs_severity = (self.kind == "spatial" and self.preset == "dong2023") or (
            self.kind == "temporal" and self.lag_s is None
        )
        if needs_severity and not 1 <= int(self.severity) <= 5:
            raise ValueError(f"noise severity must be in 1..5, got {self.severity}")
        if self.rotation_mode not in ("entries", "rigid"):
            raise ValueError(f"rotation_mode must be 'entries' or 'rigid', got {self.rotation_mode!r}")
        if self.modality not in ("camera", "lidar"):
            raise ValueError(f"temporal modality must be 'camera' or 'lidar', got {self.modality!r}")
        if self.kind == "spatial" and self.preset == "continuous" and (self.rot_deg < 0 or self.trans_m < 0):
            raise ValueError("continuous spatial noise needs rot_deg >= 0 and trans_m >= 0")

    @property
    def lag(self) -> float:
        """Temporal lag in seconds."""
        if self.lag_s is not None:
            return float(self.lag_s)
        return TEMPORAL_SWEEPS[int(self.severity) - 1] / SWEEP_HZ

    @property
    def name(self) -> str:
        """A stable key for metrics.json, e.g. ``dong2023_s3``, ``graphbev_code``,
        ``rot1.0deg_trans0.2m``, ``camera_lag_s3``, ``lidar_lag_0.25s``."""
        if self.kind == "clean":
            return "clean"
        if self.kind == "spatial":
            suffix = "" if self.rotation_mode == "entries" or self.preset == "continuous" else "_rigid"
            if self.preset == "dong2023":
                return f"dong2023_s{int(self.severity)}{suffix}"
            if self.preset == "graphbev_code":
                return f"graphbev_code{suffix}"
            return f"rot{self.rot_deg:g}deg_trans{self.trans_m:g}m"
        if self.lag_s is not None:
            return f"{self.modality}_lag_{self.lag_s:g}s"
        return f"{self.modality}_lag_s{int(self.severity)}"

    @property
    def graded_severity(self) -> int | None:
        """The severity if this setting is one of a 1..5 series (used for mean RCE)."""
        if (self.kind == "spatial" and self.preset == "dong2023") or (
            self.kind == "temporal" and self.lag_s is None
        ):
            return int(self.severity)
        return None


_SPEC = re.compile(r"^\s*(clean|spatial|temporal)\s*(?::(.*))?$")


def parse_noise(spec: str, seed: int = 0) -> NoiseSetting:
    """Parse a compact setting string (used by config lists and the CLIs).

    Grammar: ``clean`` | ``spatial:dong2023:S`` | ``spatial:graphbev_code`` |
    ``spatial:rot_deg=R,trans_m=T`` | ``temporal:S`` | ``temporal:S:lidar`` |
    ``temporal:lag=0.25:camera``; ``spatial:...:rigid`` selects the rigid rotation mode.
    """
    m = _SPEC.match(spec)
    if not m:
        raise ValueError(
            f"cannot parse noise setting {spec!r}; expected e.g. 'clean', 'spatial:dong2023:3', "
            "'spatial:graphbev_code', 'spatial:rot_deg=1,trans_m=0.1', 'temporal:3', 'temporal:3:lidar'"
        )
    kind, rest = m.group(1), (m.group(2) or "")
    parts = [p.strip() for p in rest.split(":") if p.strip()]
    try:
        if kind == "clean":
            if parts:
                raise ValueError("'clean' takes no arguments")
            return NoiseSetting(seed=seed)
        if kind == "spatial":
            mode = "rigid" if "rigid" in parts else "entries"
            parts = [p for p in parts if p != "rigid"]
            if not parts:
                raise ValueError("spatial needs a preset")
            if parts[0] == "dong2023":
                return NoiseSetting(
                    "spatial", "dong2023", severity=int(parts[1]), rotation_mode=mode, seed=seed
                )
            if parts[0] == "graphbev_code":
                return NoiseSetting("spatial", "graphbev_code", rotation_mode=mode, seed=seed)
            kv = dict(item.split("=", 1) for item in parts[0].split(","))
            unknown = set(kv) - {"rot_deg", "trans_m"}
            if unknown:
                raise ValueError(f"unknown continuous keys {sorted(unknown)}")
            return NoiseSetting(
                "spatial",
                "continuous",
                rot_deg=float(kv.get("rot_deg", 0)),
                trans_m=float(kv.get("trans_m", 0)),
                seed=seed,
            )
        modality = "camera"
        if parts and parts[-1] in ("camera", "lidar"):
            modality = parts.pop()
        if len(parts) != 1:
            raise ValueError("temporal needs exactly one severity or lag=SECONDS")
        if parts[0].startswith("lag="):
            return NoiseSetting("temporal", modality=modality, lag_s=float(parts[0][4:]), seed=seed)
        return NoiseSetting("temporal", severity=int(parts[0]), modality=modality, seed=seed)
    except (ValueError, IndexError) as e:
        raise ValueError(f"bad noise setting {spec!r}: {e}") from e


def noise_from_config(cfg) -> NoiseSetting:
    """A ``NoiseSetting`` from a ``noise/`` group node (``config/noise.py``)."""
    return NoiseSetting(
        kind=str(cfg.kind),
        preset=str(cfg.preset),
        severity=int(cfg.severity),
        rot_deg=float(cfg.rot_deg),
        trans_m=float(cfg.trans_m),
        rotation_mode=str(cfg.rotation_mode),
        modality=str(cfg.modality),
        lag_s=None if cfg.lag_s is None else float(cfg.lag_s),
        seed=int(cfg.seed),
    )


def spatial_noise_std(setting: NoiseSetting) -> tuple[float, float]:
    """(rotation std, translation std) of a Gaussian spatial preset (rad or entry units, m)."""
    if setting.preset == "dong2023":
        s = int(setting.severity) - 1
        return DONG2023_ROT[s] * 2, DONG2023_TRANS[s] * 2
    if setting.preset == "graphbev_code":
        return GRAPHBEV_CODE_ROT * 2, DONG2023_TRANS[4] * 2
    raise ValueError(f"{setting.preset} has fixed magnitudes, not stds")


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _rng(setting: NoiseSetting, token: str, camera: int) -> np.random.Generator:
    return np.random.default_rng([int(setting.seed), zlib.crc32(token.encode()), camera, 0x5A7])


def perturb_cam2lidar(cam2lidar: np.ndarray, setting: NoiseSetting, token: str) -> np.ndarray:
    """(6, 4, 4) corrupted copy of ``cam2lidar`` for one sample (identity for zero noise)."""
    out = np.array(cam2lidar, dtype=np.float64, copy=True)
    if setting.kind != "spatial":
        return out
    n = len(out)
    if setting.preset == "continuous":
        for c in range(n):
            rng = _rng(setting, token, c)
            R = _rodrigues(_unit(rng) * np.deg2rad(setting.rot_deg))
            t = _unit(rng) * setting.trans_m
            out[c, :3, :3] = R @ out[c, :3, :3]
            out[c, :3, 3] += t
        return out
    cr, ct = spatial_noise_std(setting)
    shared = setting.preset == "graphbev_code"
    for c in range(n):
        rng = _rng(setting, token, 0 if shared else c)
        if setting.rotation_mode == "entries":
            out[c, :3, :3] += rng.normal(size=(3, 3)) * cr
        else:
            out[c, :3, :3] = _rodrigues(rng.normal(size=3) * cr) @ out[c, :3, :3]
        out[c, :3, 3] += rng.normal(size=3) * ct
    return out


def camera_counterparts(
    centres: np.ndarray,
    true_cam2lidar: np.ndarray,
    told_cam2lidar: np.ndarray,
    lidar_aug: np.ndarray | None = None,
) -> np.ndarray:
    """Where the camera branch places points it saw at ``centres`` when it is told
    ``told_cam2lidar`` instead of the ``true_cam2lidar`` the images were captured with.

    A point ``p`` seen by camera ``c`` sits at ``x = inv(T_true[c]) p`` in that camera's frame;
    lifting the same pixel at the same depth with the told calibration (LSS) gives
    ``T_told[c] x``. This is exact for a point at its true depth. The camera is the one whose
    optical axis points most nearly at ``p`` (largest cosine, true calibration), so a point
    in the overlap of two cameras takes the one that sees it nearer its image centre.

    Args:
        centres: (M, 3) points in the (augmented) LiDAR frame of the boxes; NaN rows stay NaN.
        true_cam2lidar, told_cam2lidar: (C, 4, 4) camera -> original LiDAR frame.
        lidar_aug: (4, 4) original -> augmented LiDAR frame (identity if None).
    Returns: (M, 3) float64 in the frame of ``centres``.
    """
    p = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    out = np.full_like(p, np.nan)
    ok = np.isfinite(p).all(1)
    if not ok.any():
        return out
    A = np.eye(4) if lidar_aug is None else np.asarray(lidar_aug, dtype=np.float64)
    ph = np.c_[p[ok], np.ones(int(ok.sum()))] @ np.linalg.inv(A).T  # (m, 4) original frame
    true = np.asarray(true_cam2lidar, dtype=np.float64)
    told = np.asarray(told_cam2lidar, dtype=np.float64)
    cam = np.einsum("cij,mj->cmi", np.linalg.inv(true), ph)  # (C, m, 4) camera frames
    cosine = cam[..., 2] / np.maximum(np.linalg.norm(cam[..., :3], axis=-1), 1e-9)  # (C, m)
    c = cosine.argmax(0)  # (m,)
    moved = np.einsum("mij,mj->mi", told[c], cam[c, np.arange(len(c))])  # (m, 4)
    out[ok] = (moved @ A.T)[:, :3]
    return out


def _told(sample: Sample, cam2lidar: np.ndarray) -> Sample:
    """``sample`` told ``cam2lidar``, with the true calibration and the counterparts recorded.

    The counterparts so far are where the images, lifted with the calibration told so far
    (``sample.cam2lidar``; the truth unless an earlier corruption changed it), put the
    objects; the new calibration moves them on from there. That is exact after a lag, and
    after an earlier spatial corruption wherever it left an object's facing camera unchanged."""
    moved = camera_counterparts(sample.counterpart_centres, sample.cam2lidar, cam2lidar, sample.lidar_aug)
    true = sample.captured_cam2lidar.copy()
    return sample.replace(cam2lidar=cam2lidar, true_cam2lidar=true, counterparts=moved)


# Training-time misalignment: ``rigid`` (a random rigid error of uniform magnitude) or
# ``graphbev_code`` (the evaluation preset's draw, its stds scaled by a per-sample factor).
TRAIN_MISALIGN_MODES = ("rigid", "graphbev_code")


class RandomMisalign:
    """Training-time misalignment augmentation: ``(source, index, rng) -> Sample``.

    Independently, with probability ``lag_prob``, camera images from ``t - U(0, lag_max_s)``;
    with probability ``misalign_prob``, a cam2lidar error shared by the 6 cameras:

    - ``mode="rigid"``: a rigid error, rotation angle uniform in [0, rot_deg] and translation
      length uniform in [0, trans_m], about a random axis and in a random direction;
    - ``mode="graphbev_code"``: the ``graphbev_code`` evaluation draw (Gaussian noise on the 9
      rotation entries and the translation) with both stds multiplied by a per-sample factor
      uniform in [0, scale_max], so the magnitude spans zero to the evaluation's.

    The sample keeps the true calibration (``true_cam2lidar``) and records where each GT
    object's camera counterpart lies (``counterparts``), for losses and diagnostics.
    """

    def __init__(
        self,
        misalign_prob=0.0,
        rot_deg=0.0,
        trans_m=0.0,
        lag_prob=0.0,
        lag_max_s=0.0,
        mode: str = "rigid",
        scale_max: float = 1.0,
    ):
        for name, p in (("misalign_prob", misalign_prob), ("lag_prob", lag_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"data.augment.{name} must be in [0, 1], got {p}")
        if mode not in TRAIN_MISALIGN_MODES:
            raise ValueError(
                f"data.augment.misalign_mode must be one of {TRAIN_MISALIGN_MODES}, got {mode!r}"
            )
        if scale_max < 0:
            raise ValueError(f"data.augment.misalign_scale_max must be >= 0, got {scale_max}")
        self.misalign_prob, self.rot_deg, self.trans_m = float(misalign_prob), float(rot_deg), float(trans_m)
        self.lag_prob, self.lag_max_s = float(lag_prob), float(lag_max_s)
        self.mode, self.scale_max = mode, float(scale_max)

    @property
    def active(self) -> bool:
        spatial = (self.rot_deg > 0 or self.trans_m > 0) if self.mode == "rigid" else self.scale_max > 0
        return (self.misalign_prob > 0 and spatial) or (self.lag_prob > 0 and self.lag_max_s > 0)

    def __call__(self, source: SampleSource, index: int, rng: np.random.Generator) -> Sample:
        lag = float(rng.uniform(0.0, self.lag_max_s)) if rng.uniform() < self.lag_prob else 0.0
        sample = source.lagged(index, lag, "camera") if lag > 0 else source[index]
        if rng.uniform() < self.misalign_prob:
            c2l = sample.cam2lidar.copy()
            if self.mode == "rigid":
                R = _rodrigues(_unit(rng) * np.deg2rad(rng.uniform(0.0, self.rot_deg)))
                t = _unit(rng) * rng.uniform(0.0, self.trans_m)
                c2l[:, :3, :3] = R @ c2l[:, :3, :3]
                c2l[:, :3, 3] += t
            else:
                cr, ct = spatial_noise_std(NoiseSetting("spatial", "graphbev_code"))
                scale = rng.uniform(0.0, self.scale_max)
                c2l[:, :3, :3] += rng.normal(size=(3, 3)) * cr * scale
                c2l[:, :3, 3] += rng.normal(size=3) * ct * scale
            sample = _told(sample, c2l)
        return sample


class Corrupt:
    """``(source, index) -> Sample`` with one ``NoiseSetting`` applied (a dataset corruption).
    A spatial setting records the true calibration and the GT objects' camera counterparts."""

    def __init__(self, setting: NoiseSetting):
        self.setting = setting

    def __call__(self, source: SampleSource, index: int) -> Sample:
        s = self.setting
        if s.kind == "temporal":
            return source.lagged(index, s.lag, s.modality)
        sample = source[index]
        if s.kind == "spatial":
            sample = _told(sample, perturb_cam2lidar(sample.cam2lidar, s, sample.token))
        return sample


def projected_displacement(sample: Sample, setting: NoiseSetting, max_depth: float = 80.0) -> np.ndarray:
    """Pixel displacement of the sample's LiDAR points when projected with the corrupted
    ``cam2lidar`` instead of the true one, over every (point, camera) pair where the point is in
    front of the camera and inside the image under both. Returns (P,) pixels (image as stored).

    This is what a spatial setting does to LiDAR-to-image projection (DepthLSS, LocalAlign);
    ``docs/evaluation.md`` lists its median per preset.
    """
    corrupted = perturb_cam2lidar(sample.cam2lidar, setting, sample.token)
    return calibration_displacement(sample, corrupted, sample.cam2lidar, max_depth)


def calibration_displacement(
    sample: Sample, cam2lidar: np.ndarray, reference: np.ndarray, max_depth: float = 80.0
) -> np.ndarray:
    """(P,) pixel distances between the sample's LiDAR points projected with ``cam2lidar`` and
    with ``reference`` (both (6, 4, 4), any 3x3 blocks), over every (point, camera) pair in front
    of the camera (0.5 m < depth < ``max_depth``) and inside the image under both
    (``projected_displacement``'s measure, for any two calibrations: e.g. an estimate against
    the truth). ``camera_displacements`` gives them camera by camera."""
    out = camera_displacements(sample, cam2lidar, reference, max_depth)
    return np.concatenate(out) if out else np.zeros(0)


def camera_displacements(
    sample: Sample, cam2lidar: np.ndarray, reference: np.ndarray, max_depth: float = 80.0
) -> list[np.ndarray]:
    """``calibration_displacement``'s distances split by camera: one (P_c,) array per camera of
    ``sample.cam_names``, in order (empty where no point is in view under both)."""
    H, W = sample.image_size
    pts = np.c_[sample.points[:, :3].astype(np.float64), np.ones(len(sample.points))]
    pts = pts @ np.linalg.inv(sample.lidar_aug).T
    out = []
    for c in range(len(sample.cam_names)):
        uv = []
        for T in (reference[c], cam2lidar[c]):
            cam = pts @ np.linalg.inv(T).T
            p = cam[:, :3] @ sample.intrinsics[c].T
            z = p[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                q = p[:, :2] / z[:, None]
            ok = (z > 0.5) & (z < max_depth) & (q[:, 0] >= 0) & (q[:, 0] < W) & (q[:, 1] >= 0) & (q[:, 1] < H)
            uv.append((q, ok))
        both = uv[0][1] & uv[1][1]
        out.append(np.linalg.norm(uv[0][0][both] - uv[1][0][both], axis=1))
    return out
