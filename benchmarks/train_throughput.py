"""Training throughput with the real ``Trainer`` and DataLoader, the loop's overhead, and whether
the data loader keeps up.

    .venv/bin/python benchmarks/train_throughput.py                     # demo + bench, 1 and 2 threads
    .venv/bin/python benchmarks/train_throughput.py --quick             # demo, 1 thread, 6 steps
    .venv/bin/python benchmarks/train_throughput.py --presets demo --threads 1 --steps 30 --fusions concat,contrastalign
    .venv/bin/python benchmarks/train_throughput.py --presets bench --threads 2 \
        --set 'grid.xbound=[-51.2,51.2,1.6]' --set 'grid.ybound=[-51.2,51.2,1.6]' --out /tmp/grid16.json

Per preset x fusion x ``trainer.threads`` (torch threads of the training process; the data
workers always run one thread each, ``engine/run.py``), with the preset's ``trainer.num_workers``
(``--workers`` overrides it) and batch size, in one process, one after another:

1. **the DataLoader alone**: the trainer's own loader (``Trainer._loader``: same dataset,
   sampler, workers, batch size and collate) over the batches the training will use, timed
   after its first batch (worker start-up is reported apart). For a preset with a sample cache
   (``bench`` sets ``data.cache_dir``) this first pass renders and writes the samples (the
   uncached rate) into a fresh temporary cache, and a second pass reads them back (the cached
   rate, what the training then sees). ``--cache`` gives the demo preset a cache too.
2. **training**: ``Trainer.train`` for ``--warmup`` + ``--steps`` optimiser steps, with the
   logging and (disabled) progress hooks of ``contrastalign-train`` and no checkpoints. After the
   warm-up a hook resets the trainer's ``StepTimer``, so the reported figures cover the measured
   steps only: samples/s, and the overhead fraction ``1 - compute / total`` (data wait, hooks and
   loader start-up; the trainer's own measure), with its data-wait part.
3. **loader / consumption**: the loader's samples/s (the rate the training sees) over the
   training's samples/s. At >= 1.5 the workers keep ahead with a margin. The loader runs alone
   in step 1, so the ratio is optimistic when the cores are shared: during training the workers
   compete with the training threads for the 2 cores; the data-wait fraction of step 2 is the
   direct check.

Writes ``benchmarks/results/train_throughput.json``. The 2-core development machine is shared:
each run records the load average around it and ``cpu_over_wall``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, finish_context, machine, run_context, write_json  # noqa: E402

from contrastalign.config.compose import compose_config  # noqa: E402
from contrastalign.data.dataset import build_dataset  # noqa: E402
from contrastalign.engine.build import build_optimizer  # noqa: E402
from contrastalign.engine.hooks import Hook, LoggingHook, ProgressHook  # noqa: E402
from contrastalign.engine.run import autocast_dtype, loader_kwargs, seed_everything  # noqa: E402
from contrastalign.engine.trainer import ResumableSampler, Trainer  # noqa: E402
from contrastalign.models.detector import build_detector  # noqa: E402

OUT = RESULTS / "train_throughput.json"
PRESETS = ("demo", "bench")
KEEP_UP_TARGET = 1.5
OVERHEAD_TARGET = 0.05


class MeasureAfter(Hook):
    """Resets the trainer's StepTimer after ``warmup`` steps and times the steps after it."""

    def __init__(self, warmup: int):
        self.warmup = int(warmup)
        self.t0: float | None = None
        self.t_end: float | None = None
        self.samples = 0

    def after_step(self) -> None:
        t = self.trainer
        if t.step == self.warmup:
            t.timer.reset()
            self.t0 = time.perf_counter()
        elif t.step > self.warmup:
            self.samples += t.last_batch_size
            self.t_end = time.perf_counter()


def build(cfg):
    seed_everything(int(cfg.seed))
    dataset = build_dataset(cfg, "train")
    model = build_detector(cfg)
    optimizer, scheduler = build_optimizer(cfg, model)  # what contrastalign-train builds
    sampler = ResumableSampler(dataset, 1, 0, shuffle=True, seed=int(cfg.seed))
    kw = loader_kwargs(int(cfg.trainer.batch_size), int(cfg.trainer.num_workers), torch.device("cpu"))
    return dataset, model, optimizer, scheduler, sampler, kw


def time_loader(trainer: Trainer, batches: int) -> dict:
    """The trainer's epoch-0 loader over ``batches`` batches: start-up and steady samples/s."""
    t0 = time.perf_counter()
    n_samples, t_first = 0, None
    for i, batch in enumerate(trainer._loader(0)):
        if i == 0:
            t_first = time.perf_counter()
        else:
            n_samples += batch.batch_size
        if i + 1 >= batches:
            break
    t1 = time.perf_counter()
    return {
        "first_batch_s": t_first - t0,
        "samples_per_s": n_samples / max(t1 - t_first, 1e-9),
        "batches": batches,
    }


def run_one(preset: str, fusion: str, threads: int, args, cache_root: Path) -> dict:
    overrides = [f"preset={preset}", f"fusion={fusion}", f"trainer.threads={threads}"]
    if args.workers is not None:
        overrides.append(f"trainer.num_workers={args.workers}")
    if args.autocast != "none":
        overrides.append(f"trainer.autocast={args.autocast}")
    overrides += args.set
    probe = compose_config(overrides)
    cached = bool(probe.data.get("cache_dir")) or args.cache
    if cached:
        # A fresh cache: the first loader pass measures rendering, the second reading.
        cache = Path(tempfile.mkdtemp(prefix=f"{preset}-", dir=cache_root))
        overrides.append(f"data.cache_dir={cache}")
    cfg = compose_config(overrides)
    torch.set_num_threads(threads)
    dataset, model, optimizer, scheduler, sampler, kw = build(cfg)
    measure = MeasureAfter(args.warmup)
    total_steps = args.warmup + args.steps
    trainer = Trainer(
        model,
        optimizer,
        scheduler,
        dataset,
        sampler,
        kw,
        max_steps=total_steps,
        grad_clip=float(cfg.trainer.grad_clip),
        autocast_dtype=autocast_dtype(str(cfg.trainer.autocast)),
        hooks=[LoggingHook(int(cfg.trainer.log_every)), ProgressHook(disable=True), measure],
    )
    if trainer.steps_per_epoch < total_steps:
        raise SystemExit(
            f"{preset}: {total_steps} steps exceed one epoch ({trainer.steps_per_epoch} steps); "
            "lower --steps/--warmup (the loader measurement covers epoch 0 only)"
        )
    res: dict = {
        "preset": preset,
        "fusion": fusion,
        "threads": threads,
        "num_workers": int(cfg.trainer.num_workers),
        "batch_size": int(cfg.trainer.batch_size),
        "autocast": str(cfg.trainer.autocast),
        "cache": "fresh temporary cache (first pass renders, second reads)" if cached else "none",
        "overrides": list(args.set),
    }
    ctx = run_context(threads)
    loader = {"uncached": time_loader(trainer, total_steps)}
    if cached:
        loader["cached"] = time_loader(trainer, total_steps)
    res["loader"] = loader
    seen = loader["cached" if cached else "uncached"]
    trainer.train()
    t = trainer.timer
    elapsed = measure.t_end - measure.t0
    train_sps = measure.samples / elapsed
    res["train"] = {
        "steps": args.steps,
        "warmup": args.warmup,
        "samples_per_s": train_sps,
        "step_s": elapsed / args.steps,
        "overhead_fraction": t.overhead_fraction(),
        "data_wait_fraction": t.data / t.total if t.total else 0.0,
        "hooks_and_rest_fraction": t.overhead_fraction() - (t.data / t.total if t.total else 0.0),
    }
    res["loader_over_consumption"] = seen["samples_per_s"] / train_sps
    res["targets"] = {
        "overhead_fraction<=0.05": res["train"]["overhead_fraction"] <= OVERHEAD_TARGET,
        "loader_over_consumption>=1.5": res["loader_over_consumption"] >= KEEP_UP_TARGET,
    }
    res["context"] = finish_context(ctx)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma list of {PRESETS}")
    ap.add_argument("--fusions", default="concat", help="comma list of conf/fusion options")
    ap.add_argument("--threads", default="1,2", help="comma list of trainer.threads values")
    ap.add_argument("--workers", type=int, default=None, help="trainer.num_workers (default: the preset's)")
    ap.add_argument("--steps", type=int, default=30, help="measured optimiser steps")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--autocast", default="none", help="trainer.autocast: none | bf16 | fp16")
    ap.add_argument("--cache", action="store_true", help="give presets without a cache_dir a fresh cache too")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a Hydra override for every run (repeatable), e.g. --set 'grid.xbound=[-51.2,51.2,1.6]'",
    )
    ap.add_argument("--quick", action="store_true", help="demo, concat, 1 thread, 6 steps: a smoke run")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.quick:
        args.presets, args.fusions, args.threads, args.steps, args.warmup = "demo", "concat", "1", 6, 2
    out_path = args.out or (OUT.with_suffix(".quick.json") if args.quick else OUT)
    presets = [p for p in args.presets.split(",") if p]
    if set(presets) - set(PRESETS):
        raise SystemExit(f"--presets: unknown {sorted(set(presets) - set(PRESETS))}; choose from {PRESETS}")
    result = {
        "what": "training samples/s (real Trainer + DataLoader), StepTimer overhead, loader samples/s alone",
        **machine(torch.device("cpu")),
        "note": "shared 2-core CPU: timings are noisy; each run records the load average around it",
        "overrides": list(args.set),
        "runs": {},
    }
    with tempfile.TemporaryDirectory(prefix="contrastalign-throughput-") as cache_root:
        for preset in presets:
            for fusion in [f for f in args.fusions.split(",") if f]:
                for threads in [int(t) for t in args.threads.split(",")]:
                    key = f"{preset}/{fusion}/threads={threads}"
                    print(f"[{key}] ...", flush=True)
                    r = run_one(preset, fusion, threads, args, Path(cache_root))
                    result["runs"][key] = r
                    tr, ld = r["train"], r["loader"]
                    print(
                        f"  train {tr['samples_per_s']:.2f} samples/s ({tr['step_s'] * 1e3:.0f} ms/step), overhead "
                        f"{100 * tr['overhead_fraction']:.1f}% (data wait {100 * tr['data_wait_fraction']:.1f}%); "
                        + "; ".join(
                            f"loader {k} {v['samples_per_s']:.1f} samples/s (start-up {v['first_batch_s']:.2f} s)"
                            for k, v in ld.items()
                        )
                        + f"; loader/consumption {r['loader_over_consumption']:.2f}; "
                        f"load {r['context']['load_average_before'][0]:.1f}, cpu/wall {r['context']['cpu_over_wall']:.2f}",
                        flush=True,
                    )
                    write_json(out_path, result)
    print(f"wrote {out_path}  (load average now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
