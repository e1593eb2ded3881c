"""``contrastalign-viz``: write a rerun recording of N samples from any data config.

    contrastalign-viz data=synthetic n=4 out=viz.rrd
    contrastalign-viz data=nuscenes data.root=../shared/data/nuscenes-mini2 data.version=v1.0-mini n=2 out=nus.rrd

``n``, ``out`` and ``split`` are this tool's arguments; every other argument is a Hydra
override of the main config (validated by its schema). View with ``rerun viz.rrd``.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

from contrastalign.cli import tool_args
from contrastalign.config.compose import ConfigError, compose_config

OWN_ARGS = {"n": "4", "out": "viz.rrd", "split": "val"}


def main(argv: list[str] | None = None) -> int:
    parsed = tool_args(argv, __doc__, OWN_ARGS, "contrastalign-viz")
    if isinstance(parsed, int):
        return parsed
    own, overrides = parsed
    try:
        n = int(own["n"])
    except ValueError:
        print(f"contrastalign-viz: n must be an integer, got {own['n']!r}", file=sys.stderr)
        return 2
    try:
        cfg = compose_config(overrides)
    except ConfigError as e:
        print(f"contrastalign-viz: {e}", file=sys.stderr)
        return 2
    from contrastalign.data.dataset import build_dataset
    from contrastalign.viz.rerun import RerunRecorder

    try:
        dataset = build_dataset(cfg, own["split"], train=False)
    except (FileNotFoundError, ValueError) as e:
        print(f"contrastalign-viz: {e}", file=sys.stderr)
        return 2
    n = min(n, len(dataset))
    rec = RerunRecorder(own["out"])
    for i in tqdm(range(n), desc="samples", unit="sample"):
        rec.log_sample(dataset[i], frame=i)
    rec.close()
    print(f"wrote {n} samples to {own['out']}  (view: rerun {own['out']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
