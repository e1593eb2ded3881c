"""The alignment stage's cost against the detector's forward, measured side by side.

    .venv/bin/python benchmarks/align_cost.py                 # bench size, 1 thread, 4 frames
    .venv/bin/python benchmarks/align_cost.py --quick         # 1 frame, 1 repeat

At the bench preset's size (6 x 128 x 352 images, 16-beam LiDAR), ``--threads`` (default 1),
batch 1: for each of ``--frames`` val samples under each setting (clean, ``graphbev_code``,
``dong2023`` s3, ``rot_deg=1``, a camera lag of 0.3 s), the eval forward of ``fusion=concat``
with ``align=none`` and the ``align=edges`` stage alone on the same batch, alternated, median of
``--repeats`` after a warm-up; the ratio stage / forward per setting; and the stage's peak
memory (``tracemalloc``: the NumPy arrays it allocates above what it starts with). The target
(issue 31) is a ratio of at most 0.3.

Writes ``benchmarks/results/align_cost.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import statistics
import tracemalloc
import warnings
from pathlib import Path

import torch
from _common import RESULTS, Timer, finish_context, machine, run_context, write_json

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import Corrupt, parse_noise
from contrastalign.models.align import AlignFrame, AlignmentWarning, build_aligner
from contrastalign.models.detector import build_detector

SETTINGS = (
    "clean",
    "spatial:graphbev_code",
    "spatial:dong2023:3",
    "spatial:rot_deg=1,trans_m=0",
    "temporal:3",
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--settings", default=";".join(SETTINGS), help="noise settings, separated by ;")
    ap.add_argument("--quick", action="store_true", help="1 frame, 1 repeat: a smoke run")
    ap.add_argument("--out", type=Path, default=RESULTS / "align_cost.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.repeats = 1, 1
    torch.set_num_threads(args.threads)
    ctx = run_context(args.threads)
    cfg = compose_config(
        ["preset=bench", "align=edges", f"data.num_val={args.frames}", "data.cache_dir=null"]
    )
    source = build_source(cfg.data, "val")
    torch.manual_seed(0)
    model = build_detector(compose_config(["preset=bench"])).eval()
    stage = build_aligner(cfg.align).eval()
    timer = Timer(torch.device("cpu"), args.repeats)
    settings = tuple(s for s in args.settings.split(";") if s)
    out: dict = {"what": __doc__.split("\n")[0], "machine": machine(torch.device("cpu")), "settings": {}}
    print(f"{'setting':32s} {'forward':>10s} {'stage':>10s} {'ratio':>6s} {'peak MiB':>9s}")
    for spec in settings:
        setting = parse_noise(spec)
        fwd, stg, peaks = [], [], []
        for i in range(args.frames):
            sample = (
                source.lagged(i, setting.lag, "camera")
                if setting.kind == "temporal"
                else Corrupt(setting)(source, i)
            )
            batch = collate([sample])
            frame = AlignFrame.from_batch(batch, 0)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", AlignmentWarning)

                def run(mark, batch=batch, frame=frame):
                    with torch.no_grad():
                        model(batch)
                    mark("forward")
                    stage.estimate(frame)
                    mark("stage")

                t = timer.stages(run)
                tracemalloc.start()
                stage.estimate(frame)
                peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
                tracemalloc.stop()
            fwd.append(t["forward_cpu"])
            stg.append(t["stage_cpu"])
        row = {
            "forward_cpu_s": statistics.median(fwd),
            "stage_cpu_s": statistics.median(stg),
            "ratio": statistics.median(s / f for s, f in zip(stg, fwd)),
            "stage_peak_mib": max(peaks),
            "frames": args.frames,
        }
        out["settings"][spec] = row
        print(
            f"{spec:32s} {row['forward_cpu_s'] * 1e3:8.0f}ms {row['stage_cpu_s'] * 1e3:8.0f}ms {row['ratio']:6.2f} {row['stage_peak_mib']:9.1f}",
            flush=True,
        )
    out["context"] = finish_context(ctx)
    write_json(args.out, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
