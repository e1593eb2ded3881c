"""Run every benchmark in ``benchmarks/``, one after another, and print a summary (``make bench``).

    .venv/bin/python benchmarks/run_all.py                 # every benchmark at its defaults (full numbers)
    .venv/bin/python benchmarks/run_all.py --quick         # a smoke run: reduced sizes, results not kept
    .venv/bin/python benchmarks/run_all.py --only iou,model_latency
    .venv/bin/python benchmarks/run_all.py --list          # what would run, with which arguments

Every ``benchmarks/*.py`` except this file (and names starting with ``_``) is a benchmark: the
known ones in a fixed order, new ones after them in name order. Each runs as its own process
(``sys.executable``, repository root as working directory), so one benchmark's threads, memory
and failures do not touch the next. Without ``--quick`` each runs with no arguments and writes
its results to ``benchmarks/results/``.

``--quick`` reads each script's source for the options it declares and passes, where present:
``--quick``; else the reducing options of ``QUICK_ARGS`` (fewer repeats or samples, the demo
preset only, one thread). A script that declares ``--out`` writes to a temporary folder then;
for one that does not, its ``benchmarks/results/<name>.json`` is restored after it runs. Either
way a quick run leaves the committed full results as they were.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
# The benchmarks that existed when this runner was written, cheapest first; others follow.
ORDER = (
    "iou",
    "nuscenes_loading",
    "data_throughput",
    "bev_pool",
    "lidar_head_latency",
    "camera_latency",
    "model_latency",
)
# Option -> quick value, used when the script declares the option and has no --quick of its own.
QUICK_ARGS: dict[str, list[str]] = {
    "--presets": ["demo"],
    "--threads": ["1"],
    "--repeats": ["1"],
    "--reps": ["3"],
    "--n": ["6"],
}
TAIL_LINES = 15


@dataclass
class Benchmark:
    name: str
    path: Path
    options: set[str]
    args: list[str] = field(default_factory=list)
    out: str = ""


def declared_options(source: str) -> set[str]:
    """The long options a script declares with argparse (``add_argument("--x", ...)``)."""
    return set(re.findall(r"add_argument\(\s*[\"'](--[\w-]+)[\"']", source))


def discover() -> list[Benchmark]:
    scripts = {
        p.stem: p
        for p in HERE.glob("*.py")
        if p.resolve() != Path(__file__).resolve() and not p.name.startswith("_")
    }
    names = [n for n in ORDER if n in scripts] + sorted(set(scripts) - set(ORDER))
    return [Benchmark(n, scripts[n], declared_options(scripts[n].read_text())) for n in names]


def plan(benchmarks: list[Benchmark], quick: bool, out_dir: Path | None) -> None:
    for b in benchmarks:
        b.args, b.out = [], "benchmarks/results/ (its default)"
        if not quick:
            continue
        if "--quick" in b.options:
            b.args.append("--quick")
        else:
            for option, value in QUICK_ARGS.items():
                if option in b.options:
                    b.args += [option, *value]
        if "--out" in b.options and out_dir is not None:
            target = out_dir / f"{b.name}.json"
            b.args += ["--out", str(target)]
            b.out = str(target)
        else:
            b.out = "benchmarks/results/ (no --out option: restored after the run)"


def snapshot(path: Path) -> bytes | None:
    return path.read_bytes() if path.is_file() else None


def restore(path: Path, saved: bytes | None) -> bool:
    """Put ``path`` back as ``saved`` had it (None: absent); whether it had changed."""
    if saved is None:
        if path.is_file():
            path.unlink()
            return True
        return False
    if not path.is_file() or path.read_bytes() != saved:
        path.write_bytes(saved)
        return True
    return False


def run(b: Benchmark, timeout: float) -> tuple[int, float, list[str]]:
    """Run one benchmark, echoing its output; (return code, seconds, last lines of output)."""
    cmd = [sys.executable, str(b.path), *b.args]
    print(f"\n=== {b.name}: {' '.join([Path(cmd[0]).name, *cmd[1:]])}", flush=True)
    tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
    start = time.perf_counter()
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        env=os.environ.copy(),
    )
    # A watchdog, so that a benchmark that hangs without printing is stopped too.
    watchdog = threading.Timer(timeout, proc.kill)
    watchdog.start()
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            print(line, end="", flush=True)
            tail.append(line.rstrip("\n"))
        rc = proc.wait()
    except KeyboardInterrupt:
        proc.kill()
        proc.wait()
        raise
    finally:
        watchdog.cancel()
    seconds = time.perf_counter() - start
    if rc != 0 and seconds >= timeout:
        tail.append(f"killed after {timeout:.0f} s (--timeout)")
    return rc, seconds, list(tail)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced sizes; results to a temporary folder")
    ap.add_argument("--only", default="", help="comma list of benchmark names to run")
    ap.add_argument("--skip", default="", help="comma list of benchmark names to leave out")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per benchmark before it is killed")
    ap.add_argument("--list", action="store_true", help="print the plan and exit")
    args = ap.parse_args()

    benchmarks = discover()
    known = {b.name for b in benchmarks}
    only = {n for n in args.only.split(",") if n}
    skip = {n for n in args.skip.split(",") if n}
    unknown = sorted((only | skip) - known)
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {sorted(known)}", file=sys.stderr)
        return 2
    benchmarks = [b for b in benchmarks if (not only or b.name in only) and b.name not in skip]

    with tempfile.TemporaryDirectory(prefix="contrastalign-bench-") as tmp:
        plan(benchmarks, args.quick, Path(tmp) if args.quick else None)
        if args.list:
            for b in benchmarks:
                print(f"{b.name:20s} {' '.join(b.args) or '(defaults)'}  -> {b.out}")
            return 0
        rows = []
        for b in benchmarks:
            # Only the benchmark's own file is guarded: others may write their results meanwhile.
            own = RESULTS / f"{b.name}.json"
            guard = args.quick and "--out" not in b.options
            saved = snapshot(own) if guard else None
            try:
                rc, seconds, tail = run(b, args.timeout)
            finally:
                if guard and restore(own, saved):
                    print(f"(quick run: restored benchmarks/results/{own.name})")
            rows.append((b, rc, seconds, tail))

        print("\n=== summary" + (" (quick: numbers are a smoke run, not results)" if args.quick else ""))
        width = max(len(b.name) for b in benchmarks) if benchmarks else 10
        for b, rc, seconds, _ in rows:
            status = "ok" if rc == 0 else f"FAILED (exit {rc})"
            print(f"  {b.name:{width}s}  {status:18s} {seconds:8.1f} s  {' '.join(b.args) or '(defaults)'}")
        failed = [(b, tail) for b, rc, _, tail in rows if rc != 0]
        for b, tail in failed:
            print(f"\n--- {b.name}: last lines\n" + "\n".join(tail))
        if not args.quick:
            print(f"results: {RESULTS}")
        return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
