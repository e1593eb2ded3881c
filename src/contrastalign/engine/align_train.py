"""Training of ``align=contrastive``'s scorer (``models/align/contrastive.py``), self-supervised.

    OMP_NUM_THREADS=1 .venv/bin/python tools/train_align.py --out results/align_contrastive/contrastive.pt

The frames are the bench preset's synthetic train split, rendered with the calibration they
carry: that calibration is the truth, by construction (as LCCNet trains on perturbations of
known-good calibrations). Each step takes ``cameras`` random cameras of random frames; for each,
the candidates are

- the truth (candidate 0, the positive);
- ``family`` corrections drawn from the benchmark's noise families (``data/misalign.py``:
  ``dong2023`` severities 1-5 in ``entries`` mode, reduced to their nearest rotation as the
  structural step leaves them; ``graphbev_code``'s translation, its rotation being recovered by
  the structural step; the continuous preset's rotations up to 2 degrees and translations up to
  0.3 m);
- the rest at smaller, log-uniform scales (rotations 0.05-2.5 degrees, translations 1-40 cm,
  each alone or both), so that the score peaks sharply at the truth rather than only above the
  benchmark's errors.

The loss is InfoNCE over each camera's candidates (``contrastive.info_nce``). The weights file
holds ``state_dict``, ``arch`` (the scorer's sizes) and ``train`` (this run's settings, the
final loss, the wall time), written atomically.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from contrastalign.data.misalign import NoiseSetting, perturb_cam2lidar
from contrastalign.geometry.transforms import so3_exp
from contrastalign.models.align.contrastive import ContrastiveScorer, info_nce, point_features, select_points
from contrastalign.models.align.features import grey
from contrastalign.models.align.params import correction_between
from contrastalign.models.align.structure import nearest_rotation
from contrastalign.models.align.types import pixel_maps

__all__ = ["TrainFrame", "load_frames", "draw_candidates", "train_scorer", "save_weights"]


@dataclass
class TrainFrame:
    """One training frame: grey (C, H, W) float32 images, (M, 3) points and (M, 13) features
    (LiDAR frame), (C, 3, 3) pixel maps, (C, 4, 4) true cam2lidar, the token."""

    grey: np.ndarray
    xyz: np.ndarray
    feats: np.ndarray
    pixel_maps: np.ndarray
    truth: np.ndarray
    token: str


def load_frames(source, indices) -> list[TrainFrame]:
    """The frames of a clean source (``build_source(cfg.data, "train")``) at ``indices``, with
    the points the score averages over (``contrastive.select_points``)."""
    out = []
    for i in indices:
        s = source[i]
        pts = np.asarray(s.points, dtype=np.float64).copy()
        inv_aug = np.linalg.inv(s.lidar_aug)
        pts[:, :3] = pts[:, :3] @ inv_aug[:3, :3].T + inv_aug[:3, 3]
        xyz, feats = point_features(pts)
        keep = select_points(feats)
        xyz, feats = xyz[keep], feats[keep]
        out.append(
            TrainFrame(
                grey=np.stack([grey(im) for im in s.images]).astype(np.float32),
                xyz=xyz.astype(np.float32),
                feats=feats,
                pixel_maps=pixel_maps(s.intrinsics, s.post_rot, s.post_trans),
                truth=np.asarray(s.captured_cam2lidar, dtype=np.float64),
                token=str(s.token),
            )
        )
    return out


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def draw_candidates(
    rng: np.random.Generator, truth: np.ndarray, c: int, token: str, n: int, family: int
) -> np.ndarray:
    """(n, 6) corrections of camera c's true calibration (``params.py``): row 0 is zero (the
    truth), rows 1..family from the noise families, the rest at log-uniform scales."""
    out = np.zeros((n, 6))
    for k in range(1, n):
        if k <= family:
            kind = rng.integers(3)
            seed = int(rng.integers(1 << 31))
            if kind == 0:
                setting = NoiseSetting("spatial", "dong2023", severity=int(rng.integers(1, 6)), seed=seed)
            elif kind == 1:
                setting = NoiseSetting("spatial", "graphbev_code", seed=seed)
            else:
                setting = NoiseSetting(
                    "spatial",
                    "continuous",
                    rot_deg=float(rng.uniform(0, 2)),
                    trans_m=float(rng.uniform(0, 0.3)),
                    seed=seed,
                )
            told = perturb_cam2lidar(truth, setting, token)[c]
            told[:3, :3] = nearest_rotation(told[:3, :3])
            theta = correction_between(truth[c], told)
            if kind == 1:
                theta[:3] = 0.0  # the structural step recovers graphbev_code's rotation exactly
            out[k] = theta
        else:
            which = rng.integers(3)  # rotation, translation, both
            if which in (0, 2):
                out[k, :3] = _random_unit(rng) * np.deg2rad(np.exp(rng.uniform(np.log(0.05), np.log(2.5))))
            if which in (1, 2):
                out[k, 3:] = _random_unit(rng) * np.exp(rng.uniform(np.log(0.01), np.log(0.4)))
    return out


def _crop_points(frame: TrainFrame, c: int, n: int, crop: tuple[int, int], rng: np.random.Generator):
    """A random ``crop`` (h, w) of camera c's image: (the crop's grey image (h, w), its pixel map
    (3, 3), up to ``n`` random indices of the points in it at the true calibration)."""
    H, W = frame.grey.shape[1:]
    h, w = min(crop[0], H), min(crop[1], W)
    y0, x0 = int(rng.integers(H - h + 1)), int(rng.integers(W - w + 1))
    K = frame.pixel_maps[c].copy()
    K[0] -= x0 * K[2]
    K[1] -= y0 * K[2]
    T = frame.truth[c]
    x = (frame.xyz.astype(np.float64) - T[:3, 3]) @ T[:3, :3] @ K.T
    z = x[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = x[:, 0] / z, x[:, 1] / z
    idx = np.flatnonzero((z > 0.5) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
    if len(idx) > n:
        idx = rng.choice(idx, n, replace=False)
    return frame.grey[c, y0 : y0 + h, x0 : x0 + w], K, idx


def save_weights(path: str | Path, scorer: ContrastiveScorer, train: dict) -> None:
    """``{"arch", "state_dict", "train"}`` to ``path``, written to a temporary file and renamed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        torch.save({"arch": dict(scorer.arch), "state_dict": scorer.state_dict(), "train": train}, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def train_scorer(
    frames: list[TrainFrame],
    arch: dict,
    temperature: float,
    steps: int = 1500,
    cameras: int = 6,
    candidates: int = 32,
    family: int = 8,
    points: int = 512,
    crop: tuple[int, int] = (96, 192),
    lr: float = 2e-3,
    weight_decay: float = 1e-4,
    warmup: int = 50,
    seed: int = 0,
    log=print,
    log_every: int = 25,
) -> tuple[ContrastiveScorer, dict]:
    """Train a ``ContrastiveScorer`` of sizes ``arch`` on ``frames``; returns it and the record
    (settings, the loss and accuracy of the last ``log_every`` steps, the wall time).

    Each step: ``cameras`` (frame, camera) pairs drawn at random, a random ``crop`` (h, w) of
    each image encoded in one batch (the encoder is convolutional; a crop costs a fraction of
    the image), ``candidates`` candidate corrections each (``draw_candidates``), InfoNCE over them.
    AdamW with a linear warm-up and a cosine decay; gradients clipped at norm 5. A non-finite
    loss raises ``FloatingPointError`` naming the step."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    scorer = ContrastiveScorer(**arch)
    opt = torch.optim.AdamW(scorer.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps)),
    )
    t0 = time.perf_counter()
    window: list[tuple[float, float, float]] = []
    for step in range(1, steps + 1):
        pairs = []
        while len(pairs) < cameras:
            f = frames[int(rng.integers(len(frames)))]
            c = int(rng.integers(len(f.truth)))
            img, K, idx = _crop_points(f, c, points, crop, rng)
            if len(idx) >= 30:
                pairs.append((f, c, img, K, idx))
        g = torch.from_numpy(np.stack([img for _, _, img, _, _ in pairs])[:, None])
        fmaps = scorer.image(g)
        rows = []
        for k, (f, c, _, K, idx) in enumerate(pairs):
            thetas = draw_candidates(rng, f.truth, c, f.token, candidates, family)
            T = f.truth[c]
            A = np.linalg.inv(so3_exp(thetas[:, :3]) @ T[:3, :3])
            t = T[:3, 3][None] + thetas[:, 3:]
            pf = scorer.point(torch.from_numpy(f.feats[idx]))
            rows.append(
                ContrastiveScorer.score(
                    fmaps[k],
                    pf,
                    torch.from_numpy(f.xyz[idx]),
                    torch.from_numpy(A).float(),
                    torch.from_numpy(t).float(),
                    torch.from_numpy(K).float(),
                )
            )
        scores = torch.stack(rows)
        loss = info_nce(scores, temperature)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"align scorer training: the InfoNCE loss is {loss.item()} at step {step}"
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(scorer.parameters(), 5.0)
        opt.step()
        sched.step()
        with torch.no_grad():
            acc = float((scores.argmax(1) == 0).float().mean())
            gap = float((scores[:, 0] - scores[:, 1:].max(1).values).mean())
        window = (window + [(float(loss.detach()), acc, gap)])[-log_every:]
        if step % log_every == 0 or step == steps:
            m = np.mean(window, 0)
            log(
                f"step {step:5d}  loss {m[0]:.4f}  top1 {m[1]:.3f}  gap {m[2]:+.4f}  "
                f"lr {sched.get_last_lr()[0]:.2e}  {time.perf_counter() - t0:7.1f} s"
            )
    m = np.mean(window, 0)
    record = {
        "frames": len(frames),
        "steps": steps,
        "cameras": cameras,
        "candidates": candidates,
        "family": family,
        "points": points,
        "crop": list(crop),
        "lr": lr,
        "weight_decay": weight_decay,
        "temperature": temperature,
        "seed": seed,
        "final_loss": float(m[0]),
        "final_top1": float(m[1]),
        "wall_s": time.perf_counter() - t0,
    }
    return scorer.eval(), record
