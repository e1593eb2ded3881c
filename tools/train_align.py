"""Train ``align=contrastive``'s scorer on the bench preset's synthetic train split and write its
weights file (``engine/align_train.py`` does the work; ``docs/methods.md``, "align=contrastive").

    OMP_NUM_THREADS=1 .venv/bin/python tools/train_align.py \\
        --out results/align_contrastive/contrastive.pt --log results/align_contrastive/train.log

``--set`` adds Hydra overrides to ``preset=bench align=contrastive data.cache_dir=null`` (the
scorer's sizes and temperature are ``align.*``; the data ``data.*``). After training,
``--calibrate N`` runs the estimator with no margin on N train frames after the training ones,
clean and under ``dong2023`` s1, and prints the per-camera score gains over the told
calibration: a margin between the two keeps clean cameras as told and accepts corrected ones.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np


def calibrate_margin(weights: str, cfg, source, indices) -> dict:
    """Per-camera gains ``s(estimate) - s(told)`` with margin 0: clean frames and dong2023 s1."""
    from omegaconf import OmegaConf

    from contrastalign.data.misalign import Corrupt, parse_noise
    from contrastalign.models.align import AlignFrame, AlignmentWarning
    from contrastalign.models.align.contrastive import ContrastiveAligner

    kw = OmegaConf.to_container(cfg.align, resolve=True)
    kw = {k: v for k, v in kw.items() if k not in ("_target_", "run_in_training")}
    kw.update(weights=weights, margin=0.0)
    aligner = ContrastiveAligner(**kw)
    out = {}
    for spec in ("clean", "spatial:dong2023:1"):
        gains = []
        for i in indices:
            s = Corrupt(parse_noise(spec))(source, i)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", AlignmentWarning)
                est = aligner.estimate(AlignFrame.from_sample(s))
            ok = est.scores["told"] != 0
            gains += list((est.scores["final"] - est.scores["told"])[ok])
        g = np.asarray(gains)
        out[spec] = {q: float(np.percentile(g, q)) for q in (10, 50, 90, 99)} if len(g) else {}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/align_contrastive/contrastive.pt", help="the weights file")
    ap.add_argument("--log", default=None, help="also write the training log here")
    ap.add_argument("--set", action="append", default=[], help="a Hydra override (repeatable)")
    ap.add_argument("--frames", type=int, default=150, help="train frames (the first of the split)")
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--cameras", type=int, default=6, help="(frame, camera) pairs per step")
    ap.add_argument("--candidates", type=int, default=32, help="candidates per camera (1 positive)")
    ap.add_argument("--family", type=int, default=8, help="negatives from the noise families")
    ap.add_argument("--points", type=int, default=512, help="LiDAR points scored per camera")
    ap.add_argument("--crop", type=int, nargs=2, default=[96, 192], help="image crop (h w) per camera")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibrate", type=int, default=0, help="frames for the margin report")
    args = ap.parse_args(argv)

    from omegaconf import OmegaConf

    from contrastalign.config.compose import compose_config
    from contrastalign.data.dataset import build_source
    from contrastalign.engine.align_train import load_frames, save_weights, train_scorer

    overrides = ["preset=bench", "align=contrastive", "data.cache_dir=null", *args.set]
    need = args.frames + args.calibrate
    cfg = compose_config([*overrides, f"data.num_train={max(need, 1)}"])
    logf = open(args.log, "w") if args.log else None

    def log(msg: str) -> None:
        print(msg, flush=True)
        if logf:
            logf.write(msg + "\n")
            logf.flush()

    log(f"overrides: {overrides} frames={args.frames} steps={args.steps}")
    t0 = time.perf_counter()
    source = build_source(cfg.data, "train")
    frames = load_frames(source, range(args.frames))
    log(f"{len(frames)} train frames in {time.perf_counter() - t0:.1f} s")
    arch = {k: int(cfg.align[k]) for k in ("embed_dim", "image_channels", "point_hidden")}
    scorer, record = train_scorer(
        frames,
        arch,
        float(cfg.align.temperature),
        steps=args.steps,
        cameras=args.cameras,
        candidates=args.candidates,
        family=args.family,
        points=args.points,
        crop=tuple(args.crop),
        lr=args.lr,
        seed=args.seed,
        log=log,
    )
    record["overrides"] = overrides
    record["data"] = OmegaConf.to_yaml(cfg.data)
    save_weights(args.out, scorer, record)
    log(
        f"wrote {args.out}: loss {record['final_loss']:.4f}, top1 {record['final_top1']:.3f}, {record['wall_s']:.0f} s"
    )
    if args.calibrate:
        t1 = time.perf_counter()
        gains = calibrate_margin(args.out, cfg, source, range(args.frames, need))
        for spec, q in gains.items():
            log(f"gain over told, {spec}: " + "  ".join(f"p{k} {v:+.4f}" for k, v in q.items()))
        log(f"margin report in {time.perf_counter() - t1:.0f} s")
    if logf:
        logf.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
