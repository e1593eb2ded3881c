"""Where a bench-preset training step spends its time, part by part, and how far each part is
from its floor (``torch.profiler``).

    .venv/bin/python benchmarks/profile_step.py                                   # concat + contrastalign, 1 and 2 threads
    .venv/bin/python benchmarks/profile_step.py --fusions contrastalign --threads 2 --steps 8
    .venv/bin/python benchmarks/profile_step.py --set trainer.channels_last=true  # a lever's profile

For each fusion x thread count: the bench preset's model, optimiser, scheduler and training
batches (batch 2 from the cached samples; ``CONTRASTALIGN_CACHE`` as for training), ``--warmup``
steps, then ``--steps`` profiled steps of the trainer's own ``run_step``. Each part of the model
is a ``record_function`` region (forward and, where the profiler links it, its backward shows
up under ``backward``):

- image backbone (encoder + FPN), depth net (sparse depth image, dtransform, depthnet, depth
  loss), BEV pooling (the splat), camera BEV convs, LiDAR encoder (voxelisation, pillar net,
  BEV backbone), fusion (instance path + fuser; the fuser alone as its own row), decoder, head
  and assignment (TransFusion's heatmap, queries, Hungarian matching and losses), backward,
  optimiser (clip + step + schedule), data (the loader's wait).

Per part it reports ms per step, its share, the FLOPs that ``torch.utils.flop_counter`` counts
(its convolutions and matrix products: 3x the forward's, see ``part_flops``) and its *floor*: those FLOPs at the
GEMM rate measured on this machine at this thread count (a 1024^3 float32 matmul); parts with
few FLOPs are bandwidth-bound and their floor is left out. It also lists the top operators by
self CPU time. Writes ``benchmarks/results/profile_step.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, finish_context, run_context, write_cpu_runs  # noqa: E402

from contrastalign.config.compose import compose_config  # noqa: E402
from contrastalign.data.dataset import build_dataset  # noqa: E402
from contrastalign.engine.levers import apply_channels_last, apply_compile, resolve_autocast  # noqa: E402
from contrastalign.engine.optim import build_optimizer, build_scheduler  # noqa: E402
from contrastalign.engine.run import autocast_dtype, loader_kwargs, seed_everything  # noqa: E402
from contrastalign.engine.trainer import ResumableSampler, Trainer  # noqa: E402
from contrastalign.models.detector import build_detector  # noqa: E402

OUT = RESULTS / "profile_step.json"
PARTS = (
    "image backbone",
    "depth net",
    "BEV pooling",
    "camera BEV convs",
    "LiDAR encoder",
    "fusion (instance path)",
    "fuser",
    "decoder",
    "head and assignment",
    "backward",
    "optimiser",
    "data",
)


def gemm_rate(threads: int, n: int = 1024, reps: int = 5) -> float:
    """FLOP/s of an n^3 float32 matmul at this thread count (best of ``reps``)."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best


def bandwidth(threads: int, mib: int = 256, reps: int = 5) -> float:
    """Bytes/s of a large float32 copy (read + write) at this thread count."""
    torch.set_num_threads(threads)
    src = torch.ones(mib * 2**20 // 4)
    dst = torch.empty_like(src)
    dst.copy_(src)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        dst.copy_(src)
        best = min(best, time.perf_counter() - t)
    return 2 * src.numel() * 4 / best


@contextlib.contextmanager
def regions(model):
    """Wrap the model's parts in ``record_function`` regions named as ``PARTS``; yields the
    (part -> module) map used for FLOP attribution."""
    undo = []

    def wrap(obj, name: str, region: str):
        orig = getattr(obj, name)

        def wrapped(*a, **k):
            with record_function(region):
                return orig(*a, **k)

        setattr(obj, name, wrapped)
        undo.append((obj, name, orig))

    vt, fusion, head = model.view_transform, model.fusion, model.head
    modules = {}
    if model.image_encoder is not None:
        wrap(model.image_encoder, "forward", "image backbone")
        modules["image backbone"] = model.image_encoder
    if vt is not None:
        wrap(vt, "depth_and_context", "depth net")
        if hasattr(vt, "depth_loss"):
            wrap(vt, "depth_loss", "depth net")
        for name in ("splat_fused", "splat"):
            if hasattr(vt, name):
                wrap(vt, name, "BEV pooling")
        wrap(vt.bev_out, "forward", "camera BEV convs")
        modules["depth net"] = vt.depthnet
        modules["camera BEV convs"] = vt.bev_out
    if model.lidar_encoder is not None:
        wrap(model.lidar_encoder, "forward", "LiDAR encoder")
        modules["LiDAR encoder"] = model.lidar_encoder
    wrap(fusion, "forward", "fusion (instance path)")
    if hasattr(fusion, "_fuse"):
        wrap(fusion, "_fuse", "fuser")
    else:
        wrap(fusion.fuser, "forward", "fuser")
    modules["fusion (instance path)"] = fusion
    modules["fuser"] = fusion.fuser
    if getattr(head, "decoder", None) is not None:
        wrap(head.decoder, "forward", "decoder")
        modules["decoder"] = head.decoder
    wrap(head, "forward", "head and assignment")
    wrap(head, "loss", "head and assignment")
    modules["head and assignment"] = head
    try:
        yield modules
    finally:
        for obj, name, orig in reversed(undo):
            if name == "forward" and isinstance(obj, torch.nn.Module):
                obj.__dict__.pop("forward", None)
            else:
                setattr(obj, name, orig)


class ProfiledTrainer(Trainer):
    """``Trainer.run_step`` with backward and the optimiser step in their own regions."""

    def run_step(self, batch) -> None:
        t0 = time.perf_counter()
        batch = batch.to(self.dist.device)
        ctx = (
            torch.autocast(device_type=self.dist.device.type, dtype=self.autocast_dtype)
            if self.autocast_dtype is not None
            else contextlib.nullcontext()
        )
        with ctx:
            loss_dict = self.model(batch)
        total = sum(loss_dict.values())
        self.optimizer.zero_grad(set_to_none=True)
        with record_function("backward"):
            total.backward()
        with record_function("optimiser"):
            if self.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
            self.optimizer.step()
            self.scheduler.step()
        self.last_batch_size = batch.batch_size
        self.timer.compute += time.perf_counter() - t0


def region_times(prof, steps: int) -> dict[str, float]:
    """Inclusive CPU ms per step of each region, nested regions subtracted from their parents
    (the fuser from the fusion, the decoder from the head)."""
    total: dict[str, float] = {}
    for e in prof.events():
        if e.name in PARTS:
            total[e.name] = total.get(e.name, 0.0) + e.cpu_time_total / 1e3
    per = {k: v / steps for k, v in total.items()}
    for child, parent in (("fuser", "fusion (instance path)"), ("decoder", "head and assignment")):
        if child in per and parent in per:
            per[parent] -= per[child]
    return per


def part_flops(model, trainer, batch, modules) -> dict[str, float]:
    """FLOPs of one training step per part: 3x its forward FLOPs, from the module hierarchy.

    ``FlopCounterMode`` attributes forward FLOPs to the modules that run them, but it cannot
    attribute a backward op to a module reliably (autograd runs it outside every module's
    forward), so the forward is counted per part and the backward only as a whole. A
    convolution's or matmul's backward costs two forwards (the input and weight gradients), so a
    part's training FLOPs are taken as 3x its forward; ``total`` and ``total_forward`` are the
    counted ones (forward + backward of the whole step, and the forward alone).
    """
    counter = FlopCounterMode(display=False)
    with counter:
        losses = model(batch)
    by_module = counter.get_flop_counts()
    forward_total = float(sum(by_module.get("Global", {}).values()))
    backward = FlopCounterMode(display=False)
    with backward:
        sum(losses.values()).backward()
    model.zero_grad(set_to_none=True)
    # Keys are the modules' qualified names under the root's class name ("FusionDetector.head").
    root = type(model).__name__
    names = {id(m): f"{root}.{n}" if n else root for n, m in model.named_modules()}
    out = {}
    for part, mod in modules.items():
        key = names.get(id(mod))
        if key is None:
            continue
        out[part] = 3.0 * float(sum(by_module.get(key, {}).values()))
    if "fuser" in out and "fusion (instance path)" in out:
        out["fusion (instance path)"] -= out["fuser"]
    if "decoder" in out and "head and assignment" in out:
        out["head and assignment"] -= out["decoder"]
    out["total_forward"] = forward_total
    out["total"] = forward_total + float(sum(backward.get_flop_counts().get("Global", {}).values()))
    return out


def profile_one(fusion: str, threads: int, steps: int, warmup: int, overrides: list[str]) -> dict:
    cfg = compose_config(["preset=bench", f"fusion={fusion}", f"trainer.threads={threads}", *overrides])
    torch.set_num_threads(threads)
    seed_everything(0)
    dataset = build_dataset(cfg, "train")
    model = build_detector(cfg)
    if cfg.trainer.channels_last:
        apply_channels_last(model)
    if cfg.trainer.compile:
        apply_compile(model)
    opt = build_optimizer(model, float(cfg.trainer.lr), float(cfg.trainer.weight_decay))
    sched = build_scheduler(opt, float(cfg.trainer.lr), int(cfg.trainer.max_steps), 0.4, 10.0, 1e3)
    sampler = ResumableSampler(dataset, 1, 0, shuffle=True, seed=0)
    trainer = ProfiledTrainer(
        model,
        opt,
        sched,
        dataset,
        sampler,
        loader_kwargs(int(cfg.trainer.batch_size), int(cfg.trainer.num_workers), torch.device("cpu")),
        max_steps=warmup + steps,
        grad_clip=float(cfg.trainer.grad_clip),
        autocast_dtype=autocast_dtype(resolve_autocast(str(cfg.trainer.autocast), torch.device("cpu"))),
    )
    model.train()
    it = iter(trainer._loader(0))
    for _ in range(warmup):
        trainer.run_step(next(it))
    ctx = run_context(threads)
    data_s = 0.0
    with regions(model) as modules:
        t_wall = time.perf_counter()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                t = time.perf_counter()
                with record_function("data"):
                    batch = next(it)
                data_s += time.perf_counter() - t
                trainer.run_step(batch)
        wall = (time.perf_counter() - t_wall) / steps
        flops = part_flops(model, trainer, next(it), modules)
    ctx = finish_context(ctx)
    parts = region_times(prof, steps)
    parts["data"] = 1e3 * data_s / steps
    rate = gemm_rate(threads)
    bw = bandwidth(threads)
    torch.set_num_threads(threads)
    rows = []
    for p in PARTS:
        if p not in parts:
            continue
        f = flops.get(p)
        floor = 1e3 * f / rate if f else None
        rows.append(
            {
                "part": p,
                "ms": round(parts[p], 1),
                "share": round(parts[p] / (1e3 * wall), 3),
                "gflop": None if f is None else round(f / 1e9, 3),
                "floor_ms": None if floor is None else round(floor, 1),
            }
        )
    ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    top = [
        {
            "op": e.key,
            "self_ms_per_step": round(e.self_cpu_time_total / 1e3 / steps, 1),
            "calls": e.count // steps,
        }
        for e in ops
        if e.key not in PARTS
    ][:15]
    return {
        "fusion": fusion,
        "threads": threads,
        "overrides": overrides,
        "step_ms": round(1e3 * wall, 1),
        "parts": rows,
        "flops_total_gflop": round(flops["total"] / 1e9, 2),
        "flops_forward_gflop": round(flops["total_forward"] / 1e9, 2),
        "gemm_gflops": round(rate / 1e9, 1),
        "bandwidth_gbs": round(bw / 1e9, 1),
        "step_floor_ms": round(1e3 * flops["total"] / rate, 1),
        "top_ops": top,
        "context": ctx,
    }


def print_run(r: dict) -> None:
    print(
        f"\n{r['fusion']}, {r['threads']} thread(s): {r['step_ms']:.0f} ms/step; "
        f"GEMM {r['gemm_gflops']} GFLOP/s, copy {r['bandwidth_gbs']} GB/s; "
        f"{r['flops_total_gflop']} GFLOP/step -> floor {r['step_floor_ms']} ms"
    )
    print("| part | ms/step | share | GFLOP | floor ms |")
    print("|---|---:|---:|---:|---:|")
    for p in r["parts"]:
        g = "" if p["gflop"] is None else f"{p['gflop']:.2f}"
        fl = "" if p["floor_ms"] is None else f"{p['floor_ms']:.1f}"
        print(f"| {p['part']} | {p['ms']:.1f} | {100 * p['share']:.1f} % | {g} | {fl} |")
    print(
        "top operators (self CPU ms per step): "
        + ", ".join(f"{o['op']} {o['self_ms_per_step']}" for o in r["top_ops"][:10])
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fusions", default="concat,contrastalign")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], help="a Hydra override for every run (repeatable)")
    ap.add_argument("--quick", action="store_true", help="concat, 1 thread, 2 steps")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    fusions, threads = args.fusions.split(","), [int(t) for t in args.threads.split(",")]
    steps, warmup = args.steps, args.warmup
    if args.quick:
        fusions, threads, steps, warmup = ["concat"], [1], 2, 1
    os.environ.setdefault("CONTRASTALIGN_CACHE", str(Path(".cache/synthetic").absolute()))
    runs = []
    for f in fusions:
        for t in threads:
            r = profile_one(f, t, steps, warmup, args.set)
            print_run(r)
            runs.append(r)
    write_cpu_runs(args.out, runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
