"""How far misalignment moves each object in what the camera branch sees (its counterpart).

    .venv/bin/python tools/displacement.py                       # bench preset, val 0-119
    .venv/bin/python tools/displacement.py --n 600 --out d.json 'spatial:graphbev_code' temporal:3

For every GT object of the val split that the metric keeps (at least one LiDAR point, within
its class range), the BEV distance between its centre and its camera counterpart
(``data/misalign.py:camera_counterparts``) under each noise setting, as percentiles per range
bin. ``docs/methods.md`` quotes it to choose ContrastAlign-local's search radius.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from contrastalign.classes import CLASSES
from contrastalign.config.compose import compose_config
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import Corrupt, parse_noise
from contrastalign.evaluation.metrics import DetectionConfig

BINS = ((0, 20), (20, 30), (30, 40), (40, 50))
PCTS = (50, 75, 90, 95)


def displacements(source, setting, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(distance from the ego (m), BEV displacement (m)) of every kept GT object of the first n samples."""
    corrupt = Corrupt(setting)
    ranges = DetectionConfig().class_range
    dist, disp = [], []
    for i in range(min(n, len(source))):
        s = corrupt(source, i)
        r = np.hypot(*(s.boxes[:, :2] - s.ego_xy).T)
        limit = np.array([ranges[CLASSES[k]] for k in s.labels])
        keep = (s.num_lidar_pts > 0) & (r < limit)
        d = np.linalg.norm(s.counterpart_centres[:, :2] - s.boxes[:, :2], axis=1)
        keep &= np.isfinite(d)
        dist.append(r[keep])
        disp.append(d[keep])
    return np.concatenate(dist), np.concatenate(disp)


def table(dist: np.ndarray, disp: np.ndarray) -> dict:
    out = {}
    for lo, hi in (*BINS, (0, 50)):
        m = (dist >= lo) & (dist < hi)
        row = {"objects": int(m.sum())}
        for p in PCTS:
            row[f"p{p}"] = float(np.percentile(disp[m], p)) if m.any() else float("nan")
        out[f"{lo}-{hi} m"] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "settings", nargs="*", default=["spatial:graphbev_code", "spatial:dong2023:5", "temporal:3"]
    )
    ap.add_argument("--n", type=int, default=120, help="val samples")
    ap.add_argument("--set", action="append", default=[], help="a Hydra override (repeatable)")
    ap.add_argument("--out", default=None, help="write the tables as JSON")
    args = ap.parse_args(argv)
    cfg = compose_config(["preset=bench", f"data.num_val={max(args.n, 1)}", *args.set])
    source = build_source(cfg.data, "val")
    result = {}
    for spec in args.settings:
        dist, disp = displacements(source, parse_noise(spec, seed=int(cfg.eval.seed)), args.n)
        result[spec] = table(dist, disp)
        print(f"\n{spec}: BEV displacement of the camera counterpart (m), {args.n} val samples")
        print("| range | objects | " + " | ".join(f"p{p}" for p in PCTS) + " |")
        print("|---|---:|" + "---:|" * len(PCTS))
        for name, row in result[spec].items():
            print(f"| {name} | {row['objects']} | " + " | ".join(f"{row[f'p{p}']:.2f}" for p in PCTS) + " |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"n": args.n, "overrides": args.set, "settings": result}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
