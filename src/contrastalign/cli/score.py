"""``contrastalign-score``: score a nuScenes results file with this library's metric.

    contrastalign-score results_json=results.json data.root=/data/nuscenes data.version=v1.0-trainval split=val
    contrastalign-score results_json=r.json data.root=../shared/data/nuscenes-mini2 data.version=v1.0-mini
    contrastalign-score results_json=r.json data=synthetic data.num_val=64   # a synthetic-world results file

``results_json`` (required), ``split`` (default val) and ``out`` (default: beside the results file,
``<name>.metrics.json``) are this tool's arguments; the others are Hydra overrides composing the
data config (``data=nuscenes`` unless a ``data=`` override says otherwise; for the synthetic
world, the ``data.*`` and ``image.*`` values the results were made with). The results file must
cover every sample of the split, as nuscenes-devkit requires. Prints mAP, NDS and the per-class
AP and TP errors, and writes the ``metrics.json`` schema of an evaluation. The Python function
is ``contrastalign.engine.score.score_results``; ``contrastalign-eval ... results_json=PATH``
writes such a file.
"""

from __future__ import annotations

import sys
from pathlib import Path

from contrastalign.cli import tool_args
from contrastalign.config.compose import ConfigError, compose_config

OWN_ARGS = {"results_json": None, "split": "val", "out": None}
PROG = "contrastalign-score"


def default_out(results_json: str | Path) -> Path:
    p = Path(results_json)
    return p.with_name(f"{p.stem}.metrics.json")


def score(results_json: str, overrides: list[str], split: str = "val", out: str | None = None) -> dict:
    """What the command does: compose the data config, score, print, write; returns the metrics."""
    from contrastalign.engine.score import score_results
    from contrastalign.evaluation.robustness import write_metrics
    from contrastalign.evaluation.table import format_class_table, format_metrics_table

    keys = [o.split("=", 1)[0].lstrip("+~") for o in overrides]
    if "data" not in keys:
        overrides = ["data=nuscenes", *overrides]
    cfg = compose_config(overrides)
    metrics = score_results(results_json, cfg.data, split=split)
    out_path = Path(out) if out else default_out(results_json)
    write_metrics(metrics, out_path)
    print(format_metrics_table(metrics))
    print()
    print(format_class_table(metrics["clean"]))
    print(f"\nmetrics: {out_path}")
    return metrics


def main(argv: list[str] | None = None) -> int:
    parsed = tool_args(argv, __doc__, OWN_ARGS, PROG, required="results_json")
    if isinstance(parsed, int):
        return parsed
    own, overrides = parsed
    from contrastalign.evaluation.metrics import MetricInputError
    from contrastalign.evaluation.nuscenes_results import ResultsFormatError

    try:
        score(own["results_json"], overrides, own["split"], own["out"])
    except ConfigError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except (ResultsFormatError, MetricInputError, OSError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
