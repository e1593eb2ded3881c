"""How far an aligner brings each misaligned frame back: the displacement of the LiDAR points
projected with the estimated calibration instead of the true one (``misalign.projected_displacement``'s
measure), before and after, per noise setting.

    .venv/bin/python tools/alignment_recovery.py --n 600 --out recovery.json \\
        clean 'spatial:graphbev_code' 'spatial:dong2023:3' 'spatial:rot_deg=1,trans_m=0' temporal:3
    .venv/bin/python tools/alignment_recovery.py --real ../shared/data/nuscenes-mini2 --draws 20 \\
        'spatial:graphbev_code' 'spatial:dong2023:3'
    .venv/bin/python tools/alignment_recovery.py --estimator contrastive --n 100 --set data.seed=100 \\
        --set data.cache_dir=null --out contrastive.json 'spatial:dong2023:3' clean

``--estimator`` picks the aligner (``align=edges``, the default, or ``align=contrastive``, whose
weights are ``align.weights``); ``--align`` overrides go to the chosen one.

Synthetic: the bench preset's val split (``--set`` adds Hydra overrides, e.g. ``data.seed=100``).
Real (``--real ROOT``): every keyframe of a raw-layout nuScenes folder, each corrupted ``--draws``
times (noise seeds 0..draws-1). A temporal setting is scored against where each camera really
was (``data/ego_motion.camera_lag_correction`` of its true lag). Prints a table (median and p90 of
the pooled displacements, the share of frames whose median is over 1 px, seconds per frame) and
writes every frame's numbers with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np

from contrastalign.data.misalign import Corrupt, calibration_displacement, parse_noise
from contrastalign.engine.calib import true_calibration
from contrastalign.models.align import AlignmentWarning, build_aligner
from contrastalign.models.align.types import AlignFrame


def recover(aligner, sample) -> dict:
    truth = true_calibration(sample)
    est = aligner.estimate(AlignFrame.from_sample(sample))
    before = calibration_displacement(sample, sample.cam2lidar, truth)
    after = calibration_displacement(sample, est.cam2lidar, truth)
    return {
        "token": sample.token,
        "night": bool(sample.night),
        "points": int(len(sample.points)),
        "before": before,
        "after": after,
        "lag_s": est.lag_s,
        "true_lag_s": None if sample.true_cam_lag_s is None else float(np.mean(sample.true_cam_lag_s)),
        "accepted": est.accepted.tolist(),
        "confidence": est.confidence.tolist(),
        "structure": est.structure,
        "seconds": est.seconds,
        "warnings": list(est.warnings),
    }


def summary(rows: list[dict]) -> dict:
    before = np.concatenate([r["before"] for r in rows]) if rows else np.zeros(0)
    after = np.concatenate([r["after"] for r in rows]) if rows else np.zeros(0)
    med = np.array([np.median(r["after"]) if len(r["after"]) else np.nan for r in rows])

    def pct(x, q):
        return float(np.percentile(x, q)) if len(x) else float("nan")

    return {
        "frames": len(rows),
        "before_median": pct(before, 50),
        "before_p90": pct(before, 90),
        "after_median": pct(after, 50),
        "after_p90": pct(after, 90),
        "frames_over_1px": float(np.mean(med > 1.0)) if len(med) else float("nan"),
        "seconds_per_frame": float(np.mean([r["seconds"] for r in rows])) if rows else float("nan"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("settings", nargs="*", default=["clean", "spatial:graphbev_code", "spatial:dong2023:3"])
    ap.add_argument("--n", type=int, default=120, help="synthetic val samples")
    ap.add_argument("--first", type=int, default=0, help="first synthetic val sample")
    ap.add_argument("--set", action="append", default=[], help="a Hydra override (repeatable)")
    ap.add_argument(
        "--estimator", choices=("edges", "contrastive"), default="edges", help="the aligner (align=...)"
    )
    ap.add_argument("--align", action="append", default=[], help="an align.* override, e.g. share=shared")
    ap.add_argument("--real", default=None, help="a raw-layout nuScenes root (its keyframes)")
    ap.add_argument("--version", default="v1.0-mini")
    ap.add_argument("--draws", type=int, default=20, help="corruption draws per real keyframe")
    ap.add_argument("--out", default=None, help="write every frame's numbers as JSON")
    args = ap.parse_args(argv)
    from contrastalign.config.compose import compose_config
    from contrastalign.data.dataset import build_source

    align_over = [f"align.{a}" for a in args.align]
    cfg = compose_config(
        [
            "preset=bench",
            f"align={args.estimator}",
            f"data.num_val={args.first + max(args.n, 1)}",
            *args.set,
            *align_over,
        ]
    )
    aligner = build_aligner(cfg.align)
    if args.real:
        from contrastalign.data.nuscenes import NuScenesSource

        source = NuScenesSource(args.real, args.version)
        jobs = [(i, d) for i in range(len(source)) for d in range(args.draws)]
    else:
        source = build_source(cfg.data, "val")
        jobs = [(i, None) for i in range(args.first, args.first + args.n)]
    result = {
        "settings": {},
        "overrides": args.set + align_over,
        "real": args.real,
        "estimator": args.estimator,
    }
    print(
        f"{'setting':32s} {'frames':>6s} {'before med':>10s} {'p90':>7s} {'after med':>10s} {'p90':>7s} {'>1px':>6s} {'s/frame':>8s}"
    )
    for spec in args.settings:
        rows = []
        t0 = time.perf_counter()
        for i, draw in jobs:
            setting = parse_noise(spec, seed=int(cfg.eval.seed) if draw is None else draw)
            if setting.kind == "temporal":
                sample = source.lagged(i, setting.lag, setting.modality)
            else:
                sample = Corrupt(setting)(source, i)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", AlignmentWarning)
                row = recover(aligner, sample)
            row["draw"] = draw
            rows.append(row)
        s = summary(rows)
        s["wall_s"] = time.perf_counter() - t0
        result["settings"][spec] = {
            "summary": s,
            "frames": [
                {k: (float(np.median(v)) if k in ("before", "after") and len(v) else v) for k, v in r.items()}
                for r in rows
            ],
        }
        print(
            f"{spec:32s} {s['frames']:6d} {s['before_median']:10.2f} {s['before_p90']:7.2f} {s['after_median']:10.2f} "
            f"{s['after_p90']:7.2f} {s['frames_over_1px']:6.2f} {s['seconds_per_frame']:8.3f}",
            flush=True,
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
