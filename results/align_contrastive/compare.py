"""Edges vs contrastive on the same frames: the first N synthetic val frames of data.seed=100,
from the per-frame medians that tools/alignment_recovery.py writes (--out).

    .venv/bin/python results/align_contrastive/compare.py --n 100 > results/align_contrastive/comparison.md

edges: results/recovery/synthetic_s100_<setting>.json (the lead's 600-frame runs; their first N
frames are the same samples); contrastive: results/recovery/contrastive_s100_<setting>.json.
Per setting: the median and p90 over frames of each frame's median displacement (px) before and
after, the share of frames over 1 px, and the frames where one estimator ends more than 0.1 px
below the other.
"""

import argparse
import json
from pathlib import Path

import numpy as np

SETTINGS = ["spatial:dong2023:3", "spatial:rot_deg=1,trans_m=0", "spatial:graphbev_code", "clean"]


def frames(path: Path, spec: str, n: int):
    if not path.exists():
        return None
    return json.loads(path.read_text())["settings"][spec]["frames"][:n]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--root", default="results/recovery")
    args = ap.parse_args()
    root = Path(args.root)
    print(f"Per-frame median displacement (px), first {args.n} synthetic val frames of data.seed=100.\n")
    print("| setting | frames | before med / p90 | edges med / p90 | contrastive med / p90 | >1 px edges / contr. | contr. better / worse (0.1 px) | s/frame edges / contr. |")
    print("|---|---|---|---|---|---|---|---|")
    for spec in SETTINGS:
        name = spec.replace(":", "_").replace("=", "_").replace(",", "_")
        e = frames(root / f"synthetic_s100_{name}.json", spec, args.n)
        c = frames(root / f"contrastive_s100_{name}.json", spec, args.n)
        if c is None:
            continue
        before = np.array([f["before"] for f in c])
        ca = np.array([f["after"] for f in c])
        cs = np.mean([f["seconds"] for f in c])
        if e is not None:
            assert [f["token"] for f in e[: len(c)]] == [f["token"] for f in c], f"{spec}: other frames"
            ea = np.array([f["after"] for f in e[: len(c)]])
            es = np.mean([f["seconds"] for f in e[: len(c)]])
            edges = f"{np.median(ea):.2f} / {np.percentile(ea, 90):.2f}"
            over = f"{np.mean(ea > 1):.2f} / {np.mean(ca > 1):.2f}"
            vs = f"{int(np.sum(ca < ea - 0.1))} / {int(np.sum(ca > ea + 0.1))}"
            secs = f"{es:.2f} / {cs:.2f}"
        else:
            edges, over, vs, secs = "(not run)", f"- / {np.mean(ca > 1):.2f}", "-", f"- / {cs:.2f}"
        print(
            f"| {spec} | {len(c)} | {np.median(before):.2f} / {np.percentile(before, 90):.2f} | {edges} | "
            f"{np.median(ca):.2f} / {np.percentile(ca, 90):.2f} | {over} | {vs} | {secs} |"
        )


if __name__ == "__main__":
    main()
