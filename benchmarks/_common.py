"""Helpers shared by the benchmarks written after ``model_latency.py`` (not a benchmark itself:
``run_all.py`` skips names that start with ``_``).

- ``Timer``: median wall and process-CPU time per stage over repeats after warm-up.
- ``run_context`` / ``finish_context``: the start time, thread count and load average around a
  run, and ``cpu_over_wall`` (about the thread count when the run had its cores to itself).
- ``machine``: what ran the benchmark.
- ``loglog_slope``: the exponent of a power-law fit, for scaling measurements.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


class Timer:
    """Median wall and process-CPU seconds per stage over ``repeats`` rounds after ``warmup``.

    At 1 thread on a loaded machine the CPU time is the steadier figure (waiting for a core adds
    to the wall time only); with more threads it sums over them, and the wall time is the latency.
    """

    def __init__(self, device: torch.device, repeats: int, warmup: int = 1):
        self.device, self.repeats, self.warmup = device, int(repeats), int(warmup)

    def stages(self, run: Callable[[Callable[[str], None]], object]) -> dict[str, float]:
        """``run(mark)`` performs one round and calls ``mark(name)`` at the end of each stage;
        returns ``{name: wall seconds, name + "_cpu": CPU seconds}`` (medians). A stage marked
        twice in a round adds up."""
        samples: dict[str, list[float]] = {}
        for i in range(self.warmup + self.repeats):
            sync(self.device)
            last = [clocks()]
            times: dict[str, float] = {}

            def mark(name: str, times=times, last=last) -> None:
                sync(self.device)
                now = clocks()
                times[name] = times.get(name, 0.0) + now[0] - last[0][0]
                times[f"{name}_cpu"] = times.get(f"{name}_cpu", 0.0) + now[1] - last[0][1]
                last[0] = now

            run(mark)
            if i >= self.warmup:
                for k, v in times.items():
                    samples.setdefault(k, []).append(v)
        return {k: statistics.median(v) for k, v in samples.items()}

    def once(self, fn: Callable[[], object]) -> dict[str, float]:
        """``{"wall", "cpu"}`` medians of ``fn()``."""
        t = self.stages(lambda mark: (fn(), mark("t")))
        return {"wall": t["t"], "cpu": t["t_cpu"]}


def run_context(threads: int) -> dict:
    return {
        "threads": int(threads),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_average_before": [round(v, 2) for v in os.getloadavg()],
        "_t0": clocks(),
    }


def finish_context(ctx: dict) -> dict:
    """Adds the load average after the run and ``cpu_over_wall`` over the whole run."""
    t0 = ctx.pop("_t0")
    t1 = clocks()
    ctx["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    ctx["seconds"] = round(t1[0] - t0[0], 2)
    # About the thread count when no other process competed for the cores; lower means the run
    # waited for cores that other processes held.
    ctx["cpu_over_wall"] = round((t1[1] - t0[1]) / max(t1[0] - t0[0], 1e-9), 3)
    return ctx


def machine(device: torch.device) -> dict:
    return {
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or "cpu",
        "torch": torch.__version__,
        "machine": platform.platform(),
        "cpu_count": os.cpu_count(),
    }


def loglog_slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares exponent a of ``y ~ x^a``."""
    lx = [math.log(x) for x in xs]
    ly = [math.log(max(y, 1e-12)) for y in ys]
    mx, my = statistics.fmean(lx), statistics.fmean(ly)
    den = sum((x - mx) ** 2 for x in lx)
    return sum((x - mx) * (y - my) for x, y in zip(lx, ly)) / den if den else float("nan")


def write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2) + "\n")


def ms(seconds: float) -> str:
    return f"{seconds * 1e3:8.1f} ms"


def proc_kib(file: str, field: str, pid: int | str = "self") -> int | None:
    """A KiB field of ``/proc/<pid>/<file>`` (``status``: ``VmRSS``, ``VmHWM``; ``smaps_rollup``:
    ``Pss``), or None where the file or the field is missing (not Linux, the process is gone)."""
    try:
        with open(f"/proc/{pid}/{file}", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def write_cpu_runs(path: Path, runs: list) -> None:
    """``runs`` as a results file with the machine and its CPU capability (the ISA torch uses)."""
    write_json(
        Path(path),
        {
            "machine": machine(torch.device("cpu")),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "runs": runs,
        },
    )
    print(f"\nwrote {path}")
