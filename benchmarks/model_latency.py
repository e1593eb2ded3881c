"""Latency of the whole detector, module by module, and of each fusion against ``concat``.

    .venv/bin/python benchmarks/model_latency.py                  # demo + nuscenes, 1 and 2 threads
    .venv/bin/python benchmarks/model_latency.py --quick          # demo, 1 thread, 1 repeat (a smoke run)
    .venv/bin/python benchmarks/model_latency.py --presets demo --threads 2 --repeats 5
    .venv/bin/python benchmarks/model_latency.py --device cuda    # on a GPU

The detector is built from the composed config (``compose_config``) at each preset (``demo``: the
default, 128 x 352 images, tiny backbone, 128 x 128 BEV; ``nuscenes``: 256 x 704, Swin-T, 180 x 180
BEV; the view transform and pooling each preset selects are recorded under ``sizes``) with
``fusion=concat head=transfusion``, on batch 1: the first sample of the synthetic val split
rendered at the preset's image size (un-augmented). Measured in one run, per preset and thread
count, as the median of ``--repeats`` after ``--warmup`` rounds:

- ``modules``: each part alone, in train mode, on the inputs the part before it produced
  (detached, with ``requires_grad`` where the full model's input would carry a gradient):
  ``forward`` builds the graph, ``backward`` is the vector-Jacobian product with a random
  cotangent of the output's shape (what the part costs in the full backward). Parts: the image
  encoder (backbone + FPN) on the 6 images; the view transform with a new calibration on every
  call (``view_transform``, as in training, where augmentation changes it each step) and with the
  same one (``view_transform_cached``: the pooling plan is reused, as at evaluation on a fixed
  rig); the LiDAR encoder (voxelisation, pillars, BEV backbone); the fusion; the head including
  its BEV decoder (``forward``), its loss with the Hungarian assignment (``loss``) and the
  backward of that loss.
- ``fusions``: the end-to-end eval forward (``no_grad``) of every fusion that has a config file
  in ``conf/fusion/`` (so fusions added later are picked up), each with its ratio to ``concat``.
  The fusions are timed round-robin, so a change in the machine's load hits them all alike.

Every time is given twice: wall (``forward``) and process CPU time (``forward_cpu``). At 1
thread on a loaded machine the CPU time is the steadier figure (waiting for a core adds to the
wall time only); with more threads it sums over them, and the wall time is the latency.
- ``bev_pool``: pooling the preset's real frustum (its (P, 4) voxel coordinates, P = 6 D h w, and
  random (P, C) features) with ``naive`` (the reference), ``fast`` (building its ``PoolIndex``
  each call) and the cached ``PoolIndex.pool``, forward only, with ratios to ``naive``
  (``benchmarks/bev_pool.py`` has the full study).

Writes ``benchmarks/results/model_latency.json`` (``--quick``: ``model_latency.quick.json``,
unless ``--out`` is given) after every preset x threads run; ``--merge`` keeps the runs already
in the file that this invocation does not redo (e.g. ``--threads 2 --merge`` when the machine is
quiet). On the shared 2-core development machine the timings are noisy: each run records its
start time and the load average before and after it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from importlib.resources import files
from pathlib import Path

import torch

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import Batch, collate
from contrastalign.data.dataset import build_dataset
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.camera.bev_pool import PoolIndex, bev_pool
from contrastalign.models.detector import FusionDetector, build_detector

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "model_latency.json"
OUT_QUICK = ROOT / "benchmarks" / "results" / "model_latency.quick.json"
PRESETS = ("demo", "nuscenes")
BASELINE = "concat"
HEAD = "transfusion"


def available_fusions() -> list[str]:
    """Every ``conf/fusion/*.yaml``, ``concat`` first (the ratios' denominator)."""
    names = sorted(
        p.name.removesuffix(".yaml") for p in files("contrastalign.conf").joinpath("fusion").iterdir()
    )
    names = [n for n in names if not n.startswith("_")]
    if BASELINE not in names:
        raise SystemExit(f"conf/fusion/{BASELINE}.yaml is missing: the fusion ratios need it as the baseline")
    return [BASELINE] + [n for n in names if n != BASELINE]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class Timer:
    """Median wall and process-CPU seconds per stage over ``repeats`` rounds after ``warmup``.

    CPU time is the steadier figure on a shared machine at 1 thread: time spent waiting for a
    core that another process holds adds to the wall time only. With several threads it sums
    over them (spin-waits included), so there the wall time is the latency."""

    def __init__(self, device: torch.device, repeats: int, warmup: int):
        self.device, self.repeats, self.warmup = device, int(repeats), int(warmup)

    @staticmethod
    def clocks() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def stages(self, run: Callable[[Callable[[str], None]], None]) -> dict[str, float]:
        """``run(mark)`` performs one round and calls ``mark(name)`` at the end of each stage;
        returns ``{name: wall seconds, name + "_cpu": CPU seconds}``."""
        samples: dict[str, list[float]] = {}
        for i in range(self.warmup + self.repeats):
            sync(self.device)
            last = [self.clocks()]
            times: dict[str, float] = {}

            def mark(name: str, times=times, last=last) -> None:
                sync(self.device)
                now = self.clocks()
                times[name] = now[0] - last[0][0]
                times[f"{name}_cpu"] = now[1] - last[0][1]
                last[0] = now

            run(mark)
            if i >= self.warmup:
                for k, v in times.items():
                    samples.setdefault(k, []).append(v)
        return {k: statistics.median(v) for k, v in samples.items()}


def detached(x: torch.Tensor) -> torch.Tensor:
    return x.detach().clone().requires_grad_(True)


def with_new_calibration(batch: Batch, k: int) -> Batch:
    """The batch with its LiDAR augmentation moved by ``k`` micrometres in z: a different
    calibration for the pooling-plan cache (as every augmented training batch is), the same
    geometry to the cell."""
    aug = batch.lidar_aug.clone()
    aug[:, 2, 3] += 1e-6 * k
    return dataclasses.replace(batch, lidar_aug=aug)


def time_fwd_bwd(
    timer: Timer, model: torch.nn.Module, forward: Callable[[int], torch.Tensor]
) -> dict[str, float]:
    """Train-mode forward ``forward(round) -> Tensor`` and the backward of a random cotangent."""
    counter = [0]

    def run(mark):
        model.zero_grad(set_to_none=True)
        counter[0] += 1
        out = forward(counter[0])
        mark("forward")
        out.backward(torch.randn_like(out))
        mark("backward")

    return timer.stages(run)


def module_latency(model: FusionDetector, batch: Batch, timer: Timer) -> dict[str, dict[str, float]]:
    model.train()
    res: dict[str, dict[str, float]] = {}
    B, N = batch.images.shape[:2]
    with torch.no_grad():
        cam_bev = lidar_bev = None
        if model.image_encoder is not None:
            feats = model.image_encoder(batch.images.flatten(0, 1))
            feats = feats.view(B, N, *feats.shape[1:])
            cam_bev = model.view_transform(feats, batch).bev
        if model.lidar_encoder is not None:
            lidar_bev = model.lidar_encoder(batch)
        fused = model.fusion(cam_bev, lidar_bev, batch).bev
    if model.image_encoder is not None:
        images = batch.images.flatten(0, 1)
        res["image_encoder"] = time_fwd_bwd(timer, model.image_encoder, lambda _: model.image_encoder(images))
        feats_in = detached(feats)
        res["view_transform"] = time_fwd_bwd(
            timer,
            model.view_transform,
            lambda k: model.view_transform(feats_in, with_new_calibration(batch, k)).bev,
        )
        res["view_transform_cached"] = time_fwd_bwd(
            timer, model.view_transform, lambda _: model.view_transform(feats_in, batch).bev
        )
    if model.lidar_encoder is not None:
        res["lidar_encoder"] = time_fwd_bwd(timer, model.lidar_encoder, lambda _: model.lidar_encoder(batch))
    cam_in = detached(cam_bev) if cam_bev is not None else None
    lidar_in = detached(lidar_bev) if lidar_bev is not None else None
    res["fusion"] = time_fwd_bwd(timer, model.fusion, lambda _: model.fusion(cam_in, lidar_in, batch).bev)
    fused_in = detached(fused)

    def head_round(mark):
        model.head.zero_grad(set_to_none=True)
        preds = model.head(fused_in)
        mark("forward")
        loss = sum(model.head.loss(preds, batch).values())
        mark("loss")
        loss.backward()
        mark("backward")

    res["head"] = timer.stages(head_round)
    return res


def fusion_latency(
    preset: str, fusions: list[str], batch: Batch, timer: Timer, device: torch.device
) -> dict[str, dict]:
    """End-to-end eval forward of every fusion, timed round-robin; ratio to ``concat``."""
    models: dict[str, FusionDetector] = {}
    out: dict[str, dict] = {}
    for name in fusions:
        try:
            torch.manual_seed(0)
            models[name] = build_detector(preset_config(preset, name)).to(device).eval()
        except Exception as e:  # a fusion under construction must not stop the others' numbers
            out[name] = {"error": f"{type(e).__name__}: {e}".splitlines()[0]}
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in models}
    with torch.no_grad():
        for i in range(timer.warmup + timer.repeats):
            for name, model in list(models.items()):
                sync(device)
                t0 = timer.clocks()
                try:
                    model(batch)
                except Exception as e:
                    out[name] = {"error": f"{type(e).__name__}: {e}".splitlines()[0]}
                    del models[name], samples[name]
                    continue
                sync(device)
                t1 = timer.clocks()
                if i >= timer.warmup:
                    samples[name].append((t1[0] - t0[0], t1[1] - t0[1]))
    medians = {
        name: (statistics.median(t[0] for t in v), statistics.median(t[1] for t in v))
        for name, v in samples.items()
    }
    base = medians.get(BASELINE, (float("nan"), float("nan")))
    for name, (wall, cpu) in medians.items():
        out[name] = {
            "forward_eval": wall,
            "forward_eval_cpu": cpu,
            "ratio_to_concat": wall / base[0],
            "ratio_to_concat_cpu": cpu / base[1],
        }
    return {name: out[name] for name in fusions}


def pool_latency(model: FusionDetector, batch: Batch, timer: Timer, device: torch.device) -> dict:
    """Pool the preset's real frustum coordinates with random features: naive vs fast."""
    vt = model.view_transform
    coords = vt.voxel_coords(batch, vt.feature_size)
    g = vt.pool_grid
    dims = (batch.batch_size, g.Z, g.H, g.W)
    gen = torch.Generator(device=device).manual_seed(0)
    feats = torch.randn(coords.shape[0], vt.out_channels, generator=gen, device=device)
    index = PoolIndex.from_coords(coords, *dims)

    def run(mark):
        bev_pool(feats, coords, *dims, impl="naive")
        mark("naive")
        bev_pool(feats, coords, *dims, impl="fast")
        mark("fast")
        index.pool(feats)
        mark("fast_cached")

    with torch.no_grad():
        t = timer.stages(run)
    return {
        **t,
        "ratio_naive_to_fast": t["naive"] / t["fast"],
        "ratio_naive_to_fast_cached": t["naive"] / t["fast_cached"],
        "ratio_naive_to_fast_cpu": t["naive_cpu"] / t["fast_cpu"],
        "ratio_naive_to_fast_cached_cpu": t["naive_cpu"] / t["fast_cached_cpu"],
        "points": int(coords.shape[0]),
        "kept": int(index.num_kept),
        "channels": int(vt.out_channels),
        "pool_grid": [g.Z, g.H, g.W],
    }


def preset_config(preset: str, fusion: str = BASELINE):
    return compose_config([f"preset={preset}", f"fusion={fusion}", f"head={HEAD}"])


def run_preset(preset: str, fusions: list[str], timer: Timer, device: torch.device) -> dict:
    cfg = preset_config(preset)
    batch = collate([build_dataset(cfg, "val", train=False)[0]]).to(device)
    torch.manual_seed(0)
    model = build_detector(cfg).to(device)
    grid = BEVGrid.from_bounds(cfg.grid.xbound, cfg.grid.ybound)
    res: dict = {
        "sizes": {
            "image": [int(cfg.image.height), int(cfg.image.width)],
            "backbone": str(cfg.backbone.arch),
            "view_transform": str(cfg.view_transform._target_).rsplit(".", 1)[-1],
            "bev_pool": str(cfg.view_transform.bev_pool),
            "bev": [grid.H, grid.W],
            "points": int(batch.points_mask.sum()),
            "gt_boxes": int(batch.gt_boxes[0].shape[0]),
            "params_M": {
                name: sum(p.numel() for p in part.parameters()) / 1e6
                for name, part in model.named_children()
                if part is not None
            },
        }
    }
    res["modules"] = module_latency(model, batch, timer)
    timed = [v for k, v in res["modules"].items() if k != "view_transform_cached"]
    res["module_total"] = {
        f"{stage}{clock}": sum(
            v[f"{stage}{clock}"] + (v.get(f"loss{clock}", 0.0) if stage == "forward" else 0.0) for v in timed
        )
        for stage in ("forward", "backward")
        for clock in ("", "_cpu")
    }
    for name, r in res["modules"].items():
        stages = [k for k in r if not k.endswith("_cpu")]
        print(
            f"    {name:22s} "
            + "  ".join(f"{k} {r[k] * 1e3:8.1f} ms (cpu {r[k + '_cpu'] * 1e3:8.1f})" for k in stages),
            flush=True,
        )
    res["fusions"] = fusion_latency(preset, fusions, batch, timer, device)
    for name, r in res["fusions"].items():
        text = (
            r["error"]
            if "error" in r
            else f"{r['forward_eval'] * 1e3:8.1f} ms  x{r['ratio_to_concat']:.2f}  "
            f"(cpu {r['forward_eval_cpu'] * 1e3:8.1f} ms  x{r['ratio_to_concat_cpu']:.2f})"
        )
        print(f"    fusion {name:15s} {text}", flush=True)
    res["bev_pool"] = pool_latency(model, batch, timer, device)
    p = res["bev_pool"]
    print(
        f"    bev_pool naive {p['naive'] * 1e3:.1f} ms, fast {p['fast'] * 1e3:.1f} ms (x{p['ratio_naive_to_fast']:.1f}), "
        f"cached {p['fast_cached'] * 1e3:.1f} ms (x{p['ratio_naive_to_fast_cached']:.1f}); cpu ratios "
        f"x{p['ratio_naive_to_fast_cpu']:.1f}, x{p['ratio_naive_to_fast_cached_cpu']:.1f}",
        flush=True,
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma list of {PRESETS}")
    ap.add_argument("--threads", default="1,2", help="comma list of torch thread counts; 'all' = every core")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--quick", action="store_true", help="demo preset, 1 thread, 1 repeat: a smoke run")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--merge",
        action="store_true",
        help="keep the runs already in --out that this invocation does not redo",
    )
    args = ap.parse_args()
    if args.quick:
        args.presets, args.threads, args.repeats = "demo", "1", 1
    out_path = args.out or (OUT_QUICK if args.quick else OUT)
    presets = [p for p in args.presets.split(",") if p]
    unknown = sorted(set(presets) - set(PRESETS))
    if unknown:
        raise SystemExit(f"--presets: unknown {unknown}; choose from {list(PRESETS)}")
    device = torch.device(args.device)
    n_all = os.cpu_count() or 1
    threads = (
        [torch.get_num_threads()]
        if device.type == "cuda"
        else [n_all if t == "all" else int(t) for t in args.threads.split(",")]
    )
    fusions = available_fusions()
    timer = Timer(device, args.repeats, args.warmup)
    runs: dict = {}
    if args.merge and out_path.is_file():
        runs = json.loads(out_path.read_text()).get("runs", {})
    result = {
        "what": "detector latency (s), batch 1, median over repeats after warm-up; ratios within one run",
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or "cpu",
        "torch": torch.__version__,
        "machine": platform.platform(),
        "cpu_count": n_all,
        "head": HEAD,
        "fusions": fusions,
        "note": "shared 2-core CPU: timings are noisy; each run records the load average around it"
        if device.type == "cpu"
        else "",
        "runs": runs,
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    for t in threads:
        torch.set_num_threads(t)
        for preset in presets:
            print(f"[{t} thread(s)] {preset}", flush=True)
            before = list(os.getloadavg())
            started = time.strftime("%Y-%m-%d %H:%M:%S")
            res = run_preset(preset, fusions, timer, device)
            res["context"] = {
                "threads": t,
                "repeats": args.repeats,
                "warmup": args.warmup,
                "started": started,
                "load_average_before": before,
                "load_average_after": list(os.getloadavg()),
                # About the thread count when the machine was quiet; lower means the run waited
                # for cores that other processes held.
                "cpu_over_wall": (res["module_total"]["forward_cpu"] + res["module_total"]["backward_cpu"])
                / (res["module_total"]["forward"] + res["module_total"]["backward"]),
            }
            runs[f"{preset}/threads={t}"] = res
            # Written after every run, so an interrupted invocation keeps what it measured.
            out_path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
