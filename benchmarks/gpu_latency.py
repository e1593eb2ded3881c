"""End-to-end GPU latency at the nuScenes preset: concat, instances_only and contrastalign (issue 9, Q5).

    .venv/bin/python benchmarks/gpu_latency.py                         # on a GPU machine: nuScenes preset
    .venv/bin/python benchmarks/gpu_latency.py --repeats 100 --fusions concat,contrastalign,graphbev
    .venv/bin/python benchmarks/gpu_latency.py --device cpu --preset demo --repeats 3   # a CPU smoke run

The detector is built from the composed config at ``--preset`` (default ``nuscenes``: 256 x 704
images, Swin-T, DepthLSS, 180 x 180 BEV, TransFusion head; the paper's sizes) for each fusion, and
run in eval mode (``no_grad``) on batch 1: the first sample of the synthetic val split rendered at
the preset's image size (the latency does not depend on the scene's content beyond the point
count, recorded). After ``--warmup`` forwards, each of ``--repeats`` forwards is timed with CUDA
events (``torch.cuda.Event(enable_timing=True)``, synchronised per run); the fusions are timed
round-robin so that clock and thermal drift hit all of them alike. Reported: median, p10 and p90
in ms, the ratio of each median to ``concat``'s, and the paper's A100 figures beside them
(ContrastAlign paper, Table 6, the modules ablation: BEVFusion 132.9 ms, instances-only 139.2 ms, ContrastAlign 154.4 ms;
a ratio of 1.16). ``--amp fp16|bf16`` runs the forwards under autocast (the paper's numbers are
presumably fp32 or fp16; it does not say).

Without a CUDA device and without ``--device cpu`` it prints that the benchmark was not run and
exits 0 (``make bench`` on a CPU machine). Writes ``benchmarks/results/gpu_latency.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine, write_json  # noqa: E402

from contrastalign.config.compose import compose_config  # noqa: E402
from contrastalign.data.collate import collate  # noqa: E402
from contrastalign.data.dataset import build_dataset  # noqa: E402
from contrastalign.models.detector import build_detector  # noqa: E402

# ContrastAlign paper, Table 6 (A100, ms): the fusions this library names so.
PAPER_A100_MS = {"concat": 132.9, "instances_only": 139.2, "contrastalign": 154.4}
BASELINE = "concat"


class Clock:
    """Times one call: CUDA events on a GPU, ``perf_counter`` (after a no-op sync) on a CPU."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"

    def time(self, fn) -> float:
        """Seconds ``fn()`` took on the device."""
        if self.cuda:
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            fn()
            end.record()
            torch.cuda.synchronize()
            return start.elapsed_time(end) / 1e3
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    i = min(len(s) - 1, max(0, round(q * (len(s) - 1))))
    return s[i]


def run(args: argparse.Namespace, device: torch.device) -> dict:
    fusions = [f for f in args.fusions.split(",") if f]
    if BASELINE not in fusions:
        fusions.insert(0, BASELINE)
    cfgs = {f: compose_config([f"preset={args.preset}", f"fusion={f}", f"head={args.head}"]) for f in fusions}
    cfg0 = cfgs[BASELINE]
    batch = collate([build_dataset(cfg0, "val", train=False)[0]]).to(device)
    models = {}
    for name, cfg in cfgs.items():
        torch.manual_seed(0)
        models[name] = build_detector(cfg).to(device).eval()
    amp = {"none": None, "fp16": torch.float16, "bf16": torch.bfloat16}[args.amp]
    clock = Clock(device)
    samples: dict[str, list[float]] = {n: [] for n in models}

    def forward(model):
        with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
            model(batch)

    with torch.no_grad():
        for i in range(args.warmup + args.repeats):
            for name, model in models.items():
                t = clock.time(lambda m=model: forward(m))
                if i >= args.warmup:
                    samples[name].append(t)
            if i == args.warmup - 1 and device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
    base = statistics.median(samples[BASELINE])
    out = {}
    for name, ts in samples.items():
        med = statistics.median(ts)
        out[name] = {
            "median_ms": med * 1e3,
            "p10_ms": percentile(ts, 0.1) * 1e3,
            "p90_ms": percentile(ts, 0.9) * 1e3,
            "ratio_to_concat": med / base,
            "paper_a100_ms": PAPER_A100_MS.get(name),
            "paper_ratio_to_concat": (
                PAPER_A100_MS[name] / PAPER_A100_MS[BASELINE] if name in PAPER_A100_MS else None
            ),
            "params_M": sum(p.numel() for p in models[name].parameters()) / 1e6,
        }
    res = {
        "what": "end-to-end eval forward latency, batch 1, median of repeats after warm-up; fusions round-robin",
        "preset": args.preset,
        "head": args.head,
        "amp": args.amp,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "image": [int(cfg0.image.height), int(cfg0.image.width)],
        "points": int(batch.points_mask.sum()),
        "device": machine(device),
        "fusions": out,
    }
    if device.type == "cuda":
        res["peak_memory_allocated_GiB"] = torch.cuda.max_memory_allocated(device) / 2**30
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cuda (default when available) or cpu (a smoke run)")
    p.add_argument("--preset", default="nuscenes")
    p.add_argument("--head", default="transfusion")
    p.add_argument("--fusions", default="concat,instances_only,contrastalign")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--amp", choices=("none", "fp16", "bf16"), default="none")
    p.add_argument("--out", type=Path, default=RESULTS / "gpu_latency.json")
    args = p.parse_args()
    if args.repeats < 1 or args.warmup < 0:
        p.error("--repeats must be >= 1 and --warmup >= 0")
    if args.device is None:
        if not torch.cuda.is_available():
            print("gpu_latency: no CUDA device here; not run (pass --device cpu for a CPU smoke run)")
            return
        args.device = "cuda"
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        sys.exit(
            "gpu_latency: --device cuda, but torch sees no CUDA device (torch.cuda.is_available() is False)"
        )
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    res = run(args, device)
    print(
        f"{args.preset} preset, {res['image'][0]} x {res['image'][1]} images, head {args.head}, amp {args.amp}, "
        f"{res['device']['device']}"
    )
    print(f"{'fusion':16s} {'median ms':>10s} {'p10':>8s} {'p90':>8s} {'x concat':>9s}   paper A100 ms (x)")
    for name, r in res["fusions"].items():
        paper = f"{r['paper_a100_ms']:.1f} (x{r['paper_ratio_to_concat']:.2f})" if r["paper_a100_ms"] else "-"
        print(
            f"{name:16s} {r['median_ms']:10.1f} {r['p10_ms']:8.1f} {r['p90_ms']:8.1f} "
            f"{r['ratio_to_concat']:9.2f}   {paper}"
        )
    if "peak_memory_allocated_GiB" in res:
        print(f"peak memory allocated: {res['peak_memory_allocated_GiB']:.2f} GiB")
    write_json(args.out, res)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
