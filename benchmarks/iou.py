"""Speed of the exact rotated BEV IoU on one CPU thread, with a shapely loop as the baseline.

    .venv/bin/python benchmarks/iou.py            # prints a table, writes benchmarks/results/iou.json

Two box layouts, N boxes per side:
- ``scene``: what ContrastAlign's matching sees. N/5 objects with nuScenes-like sizes spread over
  the 108 m x 108 m BEV range; each side has 4 jittered proposals per object (a detector's
  duplicates) plus N/5 spurious proposals anywhere in the range.
- ``dense``: every box within 1 m of the origin, so every pair overlaps and is clipped: the
  worst case for the exact computation (the bounding-box pre-check skips nothing).

The shapely baseline builds the 2 x N polygons and loops over the N x M pairs in Python, on the
same 50 x 50 boxes, in the same run.
"""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path

import numpy as np
import shapely.affinity
import torch
from shapely.geometry import box as shapely_box

from contrastalign.geometry.iou import rotated_iou_bev

SIZES = (50, 100, 200, 500)
# (l, w) of car, truck, pedestrian, barrier, traffic cone: a spread of nuScenes footprints.
OBJECT_LW = np.array([[4.6, 1.9], [9.0, 2.5], [0.7, 0.7], [2.5, 0.5], [0.4, 0.4]])
RANGE = 54.0
OUT = Path(__file__).resolve().parent / "results" / "iou.json"


def scene_boxes(n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    n_obj = max(1, n // 5)
    objects = np.zeros((n_obj, 7))
    objects[:, :2] = rng.uniform(-RANGE, RANGE, (n_obj, 2))
    objects[:, 3:5] = OBJECT_LW[rng.integers(0, len(OBJECT_LW), n_obj)]
    objects[:, 5] = 1.5
    objects[:, 6] = rng.uniform(-math.pi, math.pi, n_obj)

    def side() -> torch.Tensor:
        dup = np.repeat(objects, 4, axis=0)
        dup[:, :2] += rng.normal(0, 0.3, (len(dup), 2))
        dup[:, 3:5] *= np.exp(rng.normal(0, 0.1, (len(dup), 2)))
        dup[:, 6] += rng.normal(0, 0.1, len(dup))
        spurious = objects[rng.integers(0, n_obj, n - len(dup))].copy()
        spurious[:, :2] = rng.uniform(-RANGE, RANGE, (len(spurious), 2))
        return torch.tensor(np.concatenate([dup, spurious])[:n], dtype=torch.float32)

    return side(), side()


def dense_boxes(n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    def side() -> torch.Tensor:
        b = np.zeros((n, 7))
        b[:, :2] = rng.uniform(-0.7, 0.7, (n, 2))
        b[:, 3:5] = rng.uniform(1.5, 5.0, (n, 2))
        b[:, 5] = 1.5
        b[:, 6] = rng.uniform(-math.pi, math.pi, n)
        return torch.tensor(b, dtype=torch.float32)

    return side(), side()


def best_time(fn, min_total: float = 0.3, max_reps: int = 200) -> float:
    """Minimum wall time of ``fn`` over repeats (the least disturbed by other load), seconds."""
    fn()
    times, start = [], time.perf_counter()
    while len(times) < max_reps and (time.perf_counter() - start < min_total or len(times) < 3):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def shapely_iou(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    def polys(boxes: np.ndarray) -> list:
        out = []
        for x, y, _, l, w, _, yaw in boxes[:, :7]:
            rect = shapely.affinity.rotate(
                shapely_box(-l / 2, -w / 2, l / 2, w / 2), yaw, (0, 0), use_radians=True
            )
            out.append(shapely.affinity.translate(rect, x, y))
        return out

    pa, pb = polys(a.double().numpy()), polys(b.double().numpy())
    out = np.zeros((len(pa), len(pb)))
    for i, p in enumerate(pa):
        for j, q in enumerate(pb):
            inter = p.intersection(q).area
            out[i, j] = inter / (p.area + q.area - inter)
    return out


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    rows = []
    for layout, make in (("scene", scene_boxes), ("dense", dense_boxes)):
        for n in SIZES:
            a, b = make(n, rng)
            iou = rotated_iou_bev(a, b)
            seconds = best_time(lambda a=a, b=b: rotated_iou_bev(a, b))
            rows.append(
                {
                    "layout": layout,
                    "n_per_side": n,
                    "ms": seconds * 1e3,
                    "us_per_pair": seconds * 1e6 / (n * n),
                    "overlapping_pairs": int((iou > 0).sum()),
                }
            )
            print(
                f"{layout:5s} {n:4d} x {n:<4d} {seconds * 1e3:9.3f} ms  ({rows[-1]['overlapping_pairs']} overlapping)"
            )

    baseline = {}
    for layout, make in (("scene", scene_boxes), ("dense", dense_boxes)):
        a, b = make(50, np.random.default_rng(1))
        t_shapely = best_time(lambda a=a, b=b: shapely_iou(a, b), min_total=1.0, max_reps=5)
        t_torch = best_time(lambda a=a, b=b: rotated_iou_bev(a, b))
        max_diff = float(np.abs(rotated_iou_bev(a, b).double().numpy() - shapely_iou(a, b)).max())
        baseline[layout] = {
            "shapely_ms": t_shapely * 1e3,
            "torch_ms": t_torch * 1e3,
            "speedup": t_shapely / t_torch,
            "max_abs_iou_diff": max_diff,
        }
        print(
            f"{layout} 50 x 50: shapely loop {t_shapely * 1e3:.2f} ms, rotated_iou_bev {t_torch * 1e3:.3f} ms: "
            f"{t_shapely / t_torch:.1f}x faster (max |IoU difference| {max_diff:.1e}, float32 vs float64)"
        )

    OUT.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "rotated_iou_bev, float32, CPU, torch.set_num_threads(1); best of repeats",
        "torch": torch.__version__,
        "shapely": shapely.__version__,
        "machine": f"{platform.machine()} {platform.processor() or platform.platform()}",
        "results": rows,
        "vs_shapely_loop_50x50": baseline,
    }
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
