"""Data throughput on one CPU thread: the synthetic world, generated fresh and read from its cache.

    .venv/bin/python benchmarks/data_throughput.py            # prints a table, writes
                                                              # benchmarks/results/data_throughput.json
    .venv/bin/python benchmarks/data_throughput.py --n 8      # quicker

Measured in one run, per image size (6 x 128 x 352, the demo size, and 6 x 256 x 704):
- ``synthetic_uncached``: ``SyntheticSource.__getitem__`` on consecutive indices (so scene
  generation is amortised over a scene's keyframes, as a data loader sees it), wall and CPU time;
- ``synthetic_cached``: the same samples read back from a filled on-disk cache;
- ``synthetic_cache_write``: generating and writing the cache.

One function per measurement, each returning a dict, so more sections (other sources) can be
added beside them. CPU time (``time.process_time``) is reported with wall time because the
machines this runs on are often shared: CPU time is the steadier figure.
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
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from contrastalign.config.world import WorldConfig  # noqa: E402
from contrastalign.data.synthetic import SyntheticSource  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "data_throughput.json"
SIZES = ((128, 352), (256, 704))
BUDGET_S = 0.25  # per sample at 6 x 128 x 352 on one core (docs/data.md)


def _config(height: int, width: int, n: int, cache_dir: str | None) -> dict:
    return dict(
        seed=0,
        num_train=n,
        num_val=0,
        image_height=height,
        image_width=width,
        cache_dir=cache_dir,
        world=WorldConfig(),
    )


def _time_indices(source: SyntheticSource, n: int) -> dict:
    wall, cpu = [], []
    for i in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        source[i]
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {
        "n": n,
        "wall_ms_median": 1e3 * statistics.median(wall),
        "wall_ms_mean": 1e3 * statistics.fmean(wall),
        "cpu_ms_mean": 1e3 * statistics.fmean(cpu),
        "samples_per_s_wall": n / sum(wall),
        "samples_per_s_cpu": n / sum(cpu),
    }


def synthetic_uncached(height: int, width: int, n: int) -> dict:
    source = SyntheticSource(_config(height, width, n, None), "train")
    return _time_indices(source, n)


def synthetic_cache_write(height: int, width: int, n: int, cache_dir: str) -> dict:
    source = SyntheticSource(_config(height, width, n, cache_dir), "train")
    out = _time_indices(source, n)
    files = list(Path(cache_dir).glob("*.npz"))
    out["mb_per_sample"] = sum(f.stat().st_size for f in files) / max(len(files), 1) / 1e6
    return out


def synthetic_cached(height: int, width: int, n: int, cache_dir: str) -> dict:
    source = SyntheticSource(_config(height, width, n, cache_dir), "train")  # a fresh reader
    return _time_indices(source, n)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=24, help="samples per measurement (3 scenes by default)")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    SyntheticSource(_config(32, 88, 1, None), "train")[0]  # warm imports and the noise tile
    report: dict = {
        "benchmark": "synthetic world data throughput on one CPU thread",
        "machine": f"{platform.machine()} {platform.platform()}",
        "numpy": np.__version__,
        "note": "shared CPU: wall times are noisy; CPU time (process_time) is the steadier figure",
        "budget_s_per_sample_128x352": BUDGET_S,
        "sizes": {},
    }
    for height, width in SIZES:
        key = f"6x{height}x{width}"
        with tempfile.TemporaryDirectory() as cache_dir:
            section = {
                "synthetic_uncached": synthetic_uncached(height, width, args.n),
                "synthetic_cache_write": synthetic_cache_write(height, width, args.n, cache_dir),
                "synthetic_cached": synthetic_cached(height, width, args.n, cache_dir),
            }
        unc, cac = section["synthetic_uncached"], section["synthetic_cached"]
        section["cached_speedup_cpu"] = unc["cpu_ms_mean"] / cac["cpu_ms_mean"]
        report["sizes"][key] = section
        print(
            f"{key}: uncached {unc['samples_per_s_wall']:.1f} samples/s wall ({unc['cpu_ms_mean']:.0f} ms CPU each), "
            f"cached {cac['samples_per_s_wall']:.1f} samples/s wall ({cac['cpu_ms_mean']:.0f} ms CPU each), "
            f"cache {section['synthetic_cache_write']['mb_per_sample']:.2f} MB/sample"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
