"""Each speed lever against today's training step, side by side, and over a 900-step training.

    .venv/bin/python benchmarks/speed_levers.py                         # concat + contrastalign, 1 and 2 threads
    .venv/bin/python benchmarks/speed_levers.py --fusions concat --threads 2 --steps 8
    .venv/bin/python benchmarks/speed_levers.py --baseline-ref 05f36d5  # also the code as it was at a commit
    .venv/bin/python benchmarks/speed_levers.py --quick

For each fusion x thread count, the bench preset's model is built once per variant from the
same seed, with its optimiser, and trained on the same cached batches (preloaded, so the data
loader plays no part), the variants taking turns step by step so that a change in the machine's
load falls on all of them alike:

- ``eager``: the code as it is, every lever off (``trainer.channels_last=false compile=false``);
- ``channels_last``: NHWC convolution stacks (``engine/levers.py``);
- ``compile``: ``torch.compile`` of the dense stacks; its first step includes the compilation,
  reported apart (``compile_s`` = first step - a steady step) and counted in the 900-step ratio;
- ``channels_last+compile``: both.

With ``--baseline-ref REF`` the script also times ``eager`` in the code of commit REF (a
temporary ``git worktree`` on ``PYTHONPATH``, in a subprocess of its own) right after the current
code's variants, so that the algorithmic changes since REF are measured too. It runs alone, not
in turns with them: a change of load between the two shows in that ratio (``docs/performance.md``).

Reported per variant: median ms per step, its speed-up over ``eager`` (and over REF), and the
speed-up of a 900-step training, compile time included: ``900 t_eager / (compile_s + 900 t)``.
Writes ``benchmarks/results/speed_levers.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, ROOT, finish_context, run_context, write_cpu_runs  # noqa: E402

OUT = RESULTS / "speed_levers.json"
VARIANTS = ("eager", "channels_last", "compile", "channels_last+compile")
STEPS_900 = 900


def _setup(fusion: str, threads: int, n_batches: int):
    from contrastalign.config.compose import compose_config
    from contrastalign.data.collate import collate
    from contrastalign.data.dataset import build_dataset

    torch.set_num_threads(threads)
    cfg = compose_config(["preset=bench", f"fusion={fusion}"])
    ds = build_dataset(cfg, "train")
    batches = [collate([ds[2 * i], ds[2 * i + 1]]) for i in range(n_batches)]
    return cfg, batches


def _model(cfg, variant: str):
    from contrastalign.engine.optim import build_optimizer
    from contrastalign.models.detector import build_detector

    torch.manual_seed(0)
    model = build_detector(cfg).train()
    if "channels_last" in variant:
        from contrastalign.engine.levers import apply_channels_last

        apply_channels_last(model)
    if "compile" in variant:
        from contrastalign.engine.levers import apply_compile

        apply_compile(model)
    opt = build_optimizer(model, float(cfg.trainer.lr), float(cfg.trainer.weight_decay))
    return model, opt


def _step(model, opt, batch, grad_clip: float) -> float:
    t = time.perf_counter()
    losses = model(batch)
    total = sum(losses.values())
    opt.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    opt.step()
    return time.perf_counter() - t


def time_variants(fusion: str, threads: int, variants, steps: int, warmup: int) -> dict:
    """Median seconds per step of each variant, round-robin; compile variants' first step apart."""
    cfg, batches = _setup(fusion, threads, max(4, min(steps, 8)))
    models = {v: _model(cfg, v) for v in variants}
    first = {}
    for v, (m, o) in models.items():
        first[v] = _step(m, o, batches[0], float(cfg.trainer.grad_clip))
    times = {v: [] for v in variants}
    for i in range(warmup + steps):
        b = batches[i % len(batches)]
        for v, (m, o) in models.items():
            dt = _step(m, o, b, float(cfg.trainer.grad_clip))
            if i >= warmup:
                times[v].append(dt)
    out = {}
    for v in variants:
        med = statistics.median(times[v])
        out[v] = {
            "step_s": med,
            "first_step_s": first[v],
            "compile_s": max(0.0, first[v] - med) if "compile" in v else 0.0,
        }
    return out


def _baseline_subprocess(ref: str, fusion: str, threads: int, steps: int, warmup: int) -> float:
    """Median seconds per eager step in the code of commit ``ref`` (a temporary worktree)."""
    with tempfile.TemporaryDirectory(prefix="ca-baseline-") as tmp:
        wt = Path(tmp) / "src"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), ref],
            check=True,
            capture_output=True,
        )
        try:
            env = dict(os.environ, PYTHONPATH=str(wt / "src"))
            here = str(Path(__file__).resolve().parent)
            code = (
                f"import sys, json; sys.path.insert(0, {here!r}); import speed_levers as s; "
                f"r = s.time_variants({fusion!r}, {threads}, ['eager'], {steps}, {warmup}); "
                "print('RESULT', json.dumps(r['eager']['step_s']))"
            )
            p = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            line = next(ln for ln in p.stdout.splitlines() if ln.startswith("RESULT"))
            return float(json.loads(line.split(" ", 1)[1]))
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fusions", default="concat,contrastalign")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--baseline-ref", default=None, help="also time eager at this commit (git worktree)")
    ap.add_argument("--quick", action="store_true", help="concat, 1 thread, eager and channels_last, 2 steps")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    fusions, threads = args.fusions.split(","), [int(t) for t in args.threads.split(",")]
    variants = args.variants.split(",")
    steps, warmup = args.steps, args.warmup
    if args.quick:
        fusions, threads, variants, steps, warmup = ["concat"], [1], ["eager", "channels_last"], 2, 1
    os.environ.setdefault("CONTRASTALIGN_CACHE", str(ROOT / ".cache" / "synthetic"))
    runs = []
    for f in fusions:
        for t in threads:
            ctx = run_context(t)
            res = time_variants(f, t, variants, steps, warmup)
            base = res["eager"]["step_s"] if "eager" in res else None
            ref_s = (
                _baseline_subprocess(args.baseline_ref, f, t, steps, warmup) if args.baseline_ref else None
            )
            ctx = finish_context(ctx)
            print(
                f"\n{f}, {t} thread(s)"
                + (f"; {args.baseline_ref}: {1e3 * ref_s:.0f} ms/step" if ref_s else "")
            )
            print(
                "| variant | ms/step | speed-up over eager | over the baseline | compile s | over 900 steps, compile included |"
            )
            print("|---|---:|---:|---:|---:|---:|")
            rows = {}
            for v, r in res.items():
                over = base / r["step_s"] if base else float("nan")
                over_ref = ref_s / r["step_s"] if ref_s else float("nan")
                ref_900 = ref_s if ref_s else base
                over_900 = (
                    STEPS_900 * ref_900 / (r["compile_s"] + STEPS_900 * r["step_s"])
                    if ref_900
                    else float("nan")
                )
                rows[v] = {
                    **r,
                    "speedup": over,
                    "speedup_over_baseline_ref": over_ref,
                    "speedup_900_steps": over_900,
                }
                print(
                    f"| {v} | {1e3 * r['step_s']:.0f} | {over:.2f} | {over_ref:.2f} | {r['compile_s']:.0f} | {over_900:.2f} |"
                )
            runs.append(
                {
                    "fusion": f,
                    "threads": t,
                    "baseline_ref": args.baseline_ref,
                    "baseline_ref_step_s": ref_s,
                    "variants": rows,
                    "context": ctx,
                }
            )
    write_cpu_runs(args.out, runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
