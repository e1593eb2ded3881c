"""``contrastalign-train``: train, then evaluate under the configured noise settings.

    contrastalign-train                                   # demo preset, synthetic world, CPU
    contrastalign-train fusion=contrastalign k=8 tau=0.1
    contrastalign-train -cd sweeps -cn tau                # a multirun ablation (sweeps/tau.yaml)
    torchrun --standalone --nproc_per_node=8 -m contrastalign.train preset=nuscenes data=nuscenes data.root=/data/nuscenes

Output layout (the run directory, ``outputs/<date>/<time>`` or ``multirun/.../<job>``):
``checkpoints/{last,best}.pt``, ``metrics.json``, ``tb/``, ``recording.rrd``, ``.hydra/``.
The job itself is ``engine/build.py:train`` (build, fit, evaluate); this module is the Hydra app:
its arguments, its output directory and its exit codes.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from contrastalign.cli import check_run_dir_override
from contrastalign.config import register_configs
from contrastalign.logs import echo

register_configs()  # the schemas and the output-directory resolvers (config/resolvers.py)


def train(
    cfg: DictConfig, out_dir: str | Path | None = None, task_overrides: list[str] | None = None
) -> dict:
    """The training job (``engine.build.train``); returns the final metrics (rank 0) or {}.

    ``out_dir`` (the run directory) and ``task_overrides`` (the command-line overrides, stored
    in checkpoints as their record) default to Hydra's; pass them to call this outside a Hydra
    app (tests). Under a parallel local launcher (joblib) each job gets its share of the cores.
    """
    from contrastalign.engine.build import train as run_training
    from contrastalign.engine.run import launcher_threads

    n_jobs = None
    if HydraConfig.initialized():
        hc = HydraConfig.get()
        out_dir = hc.runtime.output_dir if out_dir is None else out_dir
        task_overrides = list(hc.overrides.task) if task_overrides is None else task_overrides
        n_jobs = hc.launcher.get("n_jobs") if hc.launcher is not None else None
    if out_dir is None or task_overrides is None:
        raise ValueError("outside a Hydra app, train() needs out_dir=RUN_DIR and task_overrides=[...]")
    return run_training(cfg, Path(out_dir), list(task_overrides), threads=launcher_threads(n_jobs))


@hydra.main(version_base="1.3", config_path="pkg://contrastalign.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    from contrastalign.engine.checkpoint import CheckpointError

    # Warnings go through the job logging too: on stderr as before, and into train.log.
    logging.captureWarnings(True)
    try:
        metrics = train(cfg)
    except (FloatingPointError, CheckpointError, FileNotFoundError, OSError, ValueError) as e:
        echo(f"{_prog()}: error: {e}", logging.ERROR)
        sys.exit(1)
    except RuntimeError as e:
        if "DataLoader worker" not in str(e):
            raise
        echo(
            f"{_prog()}: error: a data-loading worker died ({e}); this is most often the kernel's "
            "out-of-memory killer: lower trainer.num_workers or trainer.batch_size",
            logging.ERROR,
        )
        sys.exit(1)
    # The return value is what Hydra sweepers optimise: the clean mAP.
    return float(metrics["clean"]["mAP"]) if metrics and "clean" in metrics else None


def _prog() -> str:
    if os.environ.get("WORLD_SIZE", "1") != "1":
        return f"contrastalign-train (rank {os.environ.get('RANK', '?')})"
    return "contrastalign-train"


def main() -> None:
    if os.environ.get("RANK", "0") == "0":
        err = check_run_dir_override(sys.argv[1:])
        if err:
            print(f"{_prog()}: error: {err}", file=sys.stderr)
            sys.exit(1)
    _hydra_main()


if __name__ == "__main__":
    main()
