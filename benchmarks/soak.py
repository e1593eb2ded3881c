"""Soak: train the demo preset for many steps and check that memory stops growing.

    .venv/bin/python benchmarks/soak.py                          # the full soak: 1000 steps, RSS every 50
    .venv/bin/python benchmarks/soak.py --steps 120 --every 20   # a short run that shows it works
    .venv/bin/python benchmarks/soak.py --quick                  # the same short run (make bench --quick)
    .venv/bin/python benchmarks/soak.py fusion=contrastalign     # any Hydra overrides after the options

The training is the one ``contrastalign-train`` runs (the same dataset, model, AdamW + one-cycle
schedule, ``Trainer`` with checkpoint and logging hooks, its configured TensorBoard and rerun
loggers writing into a temporary run directory), so that a leak anywhere on that path shows.
Evaluation is left out: it is not part of the training loop.

Every ``--every`` steps the resident set size (``VmRSS`` from ``/proc/self/status``; elsewhere
``resource.getrusage``'s peak, which can only grow) of this process is recorded, with the RSS of
its data-loader workers alongside (they are re-forked every epoch, so they cannot accumulate).
The check: after ``--warmup`` steps (default a fifth of the run: 200 of 1000), RSS may grow by at
most ``--max-growth`` (5%) up to the last step, i.e. ``RSS(last) / RSS(warmup) - 1 <= 0.05``;
the peak over that window is reported too. The script prints the series and the ratio, saves
them to ``benchmarks/results/soak.json`` (``--quick``: ``soak.quick.json``; or ``--out``) and
exits with status 1 when the check fails.

On the shared 2-core development machine the step times are noisy; the RSS is not affected by
the load. The run records its start time and the load average before and after it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import proc_kib  # noqa: E402

from contrastalign.config.compose import compose_config  # noqa: E402
from contrastalign.engine.build import build, fit  # noqa: E402
from contrastalign.engine.distributed import init_distributed  # noqa: E402
from contrastalign.engine.hooks import Hook  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "soak.json"
OUT_QUICK = ROOT / "benchmarks" / "results" / "soak.quick.json"
QUICK = {"steps": 120, "every": 20}


# ----------------------------------------------------------------------------- memory
def rss_kib(pid: int | str = "self") -> int | None:
    """Current resident set size of a process in KiB (``VmRSS``), or None where /proc lacks it."""
    return proc_kib("status", "VmRSS", pid)


def own_rss_kib() -> tuple[int, str]:
    """(RSS in KiB, how it was measured). ``getrusage`` gives the peak, not the current value."""
    now = rss_kib()
    if now is not None:
        return now, "VmRSS"
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak // 1024 if sys.platform == "darwin" else peak), "ru_maxrss (peak)"


def children_rss_kib() -> tuple[int, int]:
    """(summed RSS in KiB, number) of this process's direct children (the data-loader workers)."""
    total, count = 0, 0
    for task in Path("/proc/self/task").glob("*"):
        try:
            pids = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in pids:
            total += rss_kib(pid) or 0
            count += 1
    return total, count


def growth(series: list[dict], warmup: int) -> dict:
    """RSS growth after warm-up: ``end`` = RSS(last) / RSS(at warm-up) - 1 (the check) and
    ``peak`` = max RSS after warm-up / RSS(at warm-up) - 1. The warm-up reference is the first
    sample at or after step ``warmup``."""
    after = [r for r in series if r["step"] >= warmup]
    if len(after) < 2:
        raise ValueError(
            f"need two RSS samples at or after step {warmup}, got steps {[r['step'] for r in series]}"
        )
    ref = after[0]["rss_kib"]
    return {
        "from_step": after[0]["step"],
        "to_step": after[-1]["step"],
        "end": after[-1]["rss_kib"] / ref - 1.0,
        "peak": max(r["rss_kib"] for r in after) / ref - 1.0,
    }


class RSSHook(Hook):
    """Records RSS (this process and its workers) before training and every ``every`` steps."""

    def __init__(self, every: int, stream=sys.stdout):
        self.every = int(every)
        self.stream = stream
        self.series: list[dict] = []
        self.method = ""
        self._t0 = 0.0

    def record(self) -> None:
        rss, self.method = own_rss_kib()
        workers_rss, workers = children_rss_kib()
        row = {
            "step": self.trainer.step,
            "rss_kib": rss,
            "workers": workers,
            "workers_rss_kib": workers_rss,
            "elapsed_s": time.perf_counter() - self._t0,
            "loss": self.trainer.last_losses.get("loss"),
        }
        self.series.append(row)
        print(
            f"step {row['step']:5d}  rss {rss / 1024:8.1f} MiB  {workers} worker(s) {workers_rss / 1024:7.1f} MiB  "
            f"{row['elapsed_s']:7.1f} s",
            file=self.stream,
            flush=True,
        )

    def before_train(self) -> None:
        self._t0 = time.perf_counter()
        self.record()

    def after_step(self) -> None:
        if self.trainer.step % self.every == 0:
            self.record()


# ----------------------------------------------------------------------------- the run
def build_run(cfg, run_dir: Path, hook: Hook):
    """The training run ``contrastalign-train`` builds (``engine/build.py:build``, CPU, one
    process), with ``hook`` added; ``fit`` trains it, without the final evaluation."""
    run = build(cfg, run_dir, [], info=init_distributed("cpu"))
    run.trainer.register(hook)
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1000, help="training steps (default 1000)")
    ap.add_argument("--every", type=int, default=50, help="record RSS every this many steps (default 50)")
    ap.add_argument(
        "--warmup", type=int, default=None, help="steps before the growth check starts (default steps // 5)"
    )
    ap.add_argument(
        "--max-growth", type=float, default=0.05, help="allowed RSS growth after warm-up (default 0.05)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the machine is shared)")
    ap.add_argument("--quick", action="store_true", help=f"--steps {QUICK['steps']} --every {QUICK['every']}")
    ap.add_argument(
        "--out", type=Path, default=None, help="results file (default benchmarks/results/soak.json)"
    )
    ap.add_argument("overrides", nargs="*", help="Hydra overrides on top of the demo preset")
    args = ap.parse_args()
    if args.quick:
        args.steps, args.every = QUICK["steps"], QUICK["every"]
    warmup = args.steps // 5 if args.warmup is None else args.warmup
    if args.every < 1 or args.steps < 1 or not 0 <= warmup < args.steps:
        ap.error(
            f"need --steps >= 1, --every >= 1 and 0 <= --warmup < --steps (got {args.steps}, {args.every}, {warmup})"
        )
    out = args.out or (OUT_QUICK if args.quick else OUT)

    torch.set_num_threads(args.threads)
    # As the recorded runs: no training-batch visualisation (the demo preset logs one every 50 steps).
    overrides = [
        f"trainer.max_steps={args.steps}",
        "trainer.progress=false",
        "logger.viz_every=0",
        *args.overrides,
    ]
    cfg = compose_config(overrides)
    load_before = os.getloadavg()
    started = datetime.now().isoformat(timespec="seconds")
    print(
        f"soak: {args.steps} steps of the demo preset, RSS every {args.every}; overrides {overrides}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="contrastalign-soak-") as tmp:
        rss = RSSHook(args.every)
        run = build_run(cfg, Path(tmp), rss)
        trainer = run.trainer
        try:
            wall = fit(run)
        finally:
            if run.logging is not None:
                run.logging.close()
        if rss.series[-1]["step"] != trainer.step:
            rss.record()
    g = growth(rss.series, warmup)
    passed = g["end"] <= args.max_growth
    result = {
        "what": "RSS of a demo-preset training process over a long run (benchmarks/soak.py)",
        "started": started,
        "machine": platform.node(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "threads": args.threads,
        "overrides": overrides,
        "steps": args.steps,
        "every": args.every,
        "warmup": warmup,
        "measured_with": rss.method,
        "series": rss.series,
        "growth": g,
        "max_growth": args.max_growth,
        "passed": passed,
        "wall_s": wall,
        "steps_per_s": args.steps / wall if wall > 0 else None,
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg(),
        "note": "RSS in KiB. Step times are noisy on a shared machine; the RSS check is not.",
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"\nRSS growth from step {g['from_step']} to {g['to_step']}: {100 * g['end']:+.2f}% at the end, "
        f"{100 * g['peak']:+.2f}% at the peak (allowed {100 * args.max_growth:.0f}%): "
        f"{'ok' if passed else 'FAILED'}\n{args.steps} steps in {wall:.0f} s; results: {out}",
        flush=True,
    )
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
