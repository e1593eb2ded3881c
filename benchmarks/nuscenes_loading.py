"""Speed of the nuScenes reader on one CPU thread, on the real frames of ``nuscenes-mini2``.

    .venv/bin/python benchmarks/nuscenes_loading.py   # prints a table, writes benchmarks/results/nuscenes_loading.json

Measured in one run, best and median of repeats:
- opening the source (loading and indexing the 12 tables);
- ``NuScenesSource.__getitem__`` (one keyframe: a 34.7k-point ``.pcd.bin``, six 1600 x 900 JPEGs,
  calibration, ~50 boxes);
- its parts: the point file alone, and the six JPEG decodes alone (``Image.load``, without the
  copy into NumPy), so the share of each is a ratio within the same run.

Pass ``--root`` for another dataset in the raw layout (e.g. a full v1.0-trainval) and
``--version`` for its version folder.
"""

from __future__ import annotations

import os

# One thread: the figure is per data-loader worker.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import PIL  # noqa: E402
from PIL import Image  # noqa: E402

from contrastalign.classes import CAMERAS  # noqa: E402
from contrastalign.data.nuscenes import NuScenesSource, load_points  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = REPO.parent / "shared" / "data" / "nuscenes-mini2"
OUT = REPO / "benchmarks" / "results" / "nuscenes_loading.json"


def timings(fn, reps: int) -> list[float]:
    fn()  # warm the page cache
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def summary(ts: list[float]) -> dict:
    return {"best_ms": 1e3 * min(ts), "median_ms": 1e3 * statistics.median(ts), "reps": len(ts)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    ap.add_argument("--version", default="v1.0-mini")
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()

    open_t = timings(lambda: NuScenesSource(args.root, args.version), max(3, args.reps // 2))
    src = NuScenesSource(args.root, args.version)
    n = len(src)
    idx = iter(range(10**9))

    def get():
        return src[next(idx) % n]

    sample_t = timings(get, args.reps)
    # The same files __getitem__ reads, timed alone.
    files = src.sensor_files(0)
    lidar_file = files["LIDAR_TOP"]
    jpgs = [files[c] for c in CAMERAS]
    points_t = timings(lambda: load_points(lidar_file), args.reps)
    decode_t = timings(lambda: [Image.open(p).load() for p in jpgs], args.reps)

    best = min(sample_t)
    result = {
        "benchmark": "NuScenesSource on one CPU thread; best and median of repeats",
        "dataset": f"{args.root.name} ({args.version}, {n} keyframes)",
        "machine": f"{platform.machine()} {platform.platform()}",
        "numpy": np.__version__,
        "pillow": PIL.__version__,
        "note": "shared 2-core machine: timings are noisy; compare ratios within one run",
        "open_source": summary(open_t),
        "getitem": summary(sample_t),
        "getitem_samples_per_s": 1.0 / best,
        "points_file": summary(points_t),
        "six_jpeg_decodes": summary(decode_t),
        "jpeg_share_of_getitem": min(decode_t) / best,
        "points_share_of_getitem": min(points_t) / best,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'step':<22}{'best ms':>10}{'median ms':>11}")
    for key in ("open_source", "getitem", "points_file", "six_jpeg_decodes"):
        print(f"{key:<22}{result[key]['best_ms']:>10.1f}{result[key]['median_ms']:>11.1f}")
    print(
        f"__getitem__: {result['getitem_samples_per_s']:.1f} samples/s; JPEG decoding is "
        f"{100 * result['jpeg_share_of_getitem']:.0f}% of it, the point file "
        f"{100 * result['points_share_of_getitem']:.0f}%"
    )
    print("wrote", OUT)


if __name__ == "__main__":
    main()
