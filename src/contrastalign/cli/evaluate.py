"""``contrastalign-eval``: evaluate a checkpoint under noise settings; print a table, write metrics.json.

    contrastalign-eval checkpoint=outputs/2026-12-13/10-00-00/checkpoints/last.pt
    contrastalign-eval checkpoint=PATH noise=spatial noise.preset=graphbev_code
    contrastalign-eval checkpoint=PATH 'eval.noise=[clean,spatial:dong2023:5,temporal:3:lidar]' out=m.json
    torchrun --standalone --nproc_per_node=2 -m contrastalign.cli.evaluate checkpoint=PATH

    contrastalign-eval checkpoint=PATH results_json=results.json     # also the nuScenes results file
    contrastalign-eval checkpoint=PATH data=nuscenes data.root=/data/nuscenes data.version=v1.0-test \
        split=test results_json=submission.json                         # predictions only (no annotations)

Every evaluation gets a new directory, ``<training run>/eval/<date>_<time>/`` (``run_dir=DIR``
to choose it), holding ``metrics.json``, ``config.yaml`` (the resolved config used),
``overrides.yaml`` (these overrides and the checkpoint's training overrides), ``checkpoint.json``
(the file read, with its step and SHA-256) and ``eval.log`` (what it printed): a second evaluation
never overwrites the first. ``checkpoint``, ``out`` (a copy of metrics.json), ``split`` (default
val; ``test``, ``mini_train`` and ``mini_val`` for nuScenes), ``results_json`` (the clean setting's
predictions in the nuScenes results format; other settings beside it as
``<name>.<kind>_<setting>.json``) and ``run_dir`` are this tool's arguments. Several checkpoints:
one call each (``for c in A B; do contrastalign-eval checkpoint=$c; done``; README, "Why
contrastalign-eval is not a Hydra app"). Every other argument is a Hydra override of the
checkpoint's stored, resolved config (the config it was trained as,
``engine/run.py:checkpoint_config``): ``data.*``, ``eval.*``,
``noise.*``, the ``data=<option>`` and ``noise=<option>`` group overrides (which replace that
section by the option's), the inference-only ``fusion.match_threshold``,
``fusion.viz_score_threshold``, ``fusion.oracle`` and ``fusion.oracle_radius``,
``trainer.threads`` and ``device``; any other override is refused, naming it. By default the
checkpoint is evaluated as its run evaluated it. A single ``noise=...`` group override evaluates
clean plus that setting; otherwise ``eval.noise`` is used. ``trainer.threads=N`` (N > 0) sets torch's
threads, as in training; the count used is recorded in the metrics' ``run.threads``.
"""

from __future__ import annotations

import logging
import os

from contrastalign.cli import tool_args
from contrastalign.config.compose import ConfigError
from contrastalign.logs import echo

OWN_ARGS = {"checkpoint": None, "out": None, "split": "val", "results_json": None, "run_dir": None}


def main(argv: list[str] | None = None) -> int:
    parsed = tool_args(argv, __doc__, OWN_ARGS, "contrastalign-eval", required="checkpoint")
    if isinstance(parsed, int):
        return parsed
    own, overrides = parsed
    from contrastalign.engine.checkpoint import CheckpointError
    from contrastalign.engine.eval_job import evaluate_checkpoint

    try:
        evaluate_checkpoint(
            own["checkpoint"],
            overrides,
            own["out"],
            own["split"],
            results_json=own["results_json"],
            run_dir=own["run_dir"],
            log_file=True,
        )
    except (ConfigError, CheckpointError, OSError, ValueError) as e:
        prog = "contrastalign-eval"
        if os.environ.get("WORLD_SIZE", "1") != "1":
            prog += f" (rank {os.environ.get('RANK', '?')})"
        echo(f"{prog}: error: {e}", logging.ERROR)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
