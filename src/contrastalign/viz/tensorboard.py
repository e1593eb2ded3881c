"""TensorBoard behind the ``Logger`` interface: scalars, BEV images, hparams."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.tensorboard import SummaryWriter

from contrastalign.viz.rerun import bev_to_rgb

__all__ = ["TensorBoardLogger"]


def _hparam_value(v):
    if isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


class TensorBoardLogger:
    def __init__(self, log_dir: str | Path):
        self.writer = SummaryWriter(log_dir=str(log_dir))

    def log_scalars(self, scalars: dict[str, float], step: int) -> None:
        for k, v in scalars.items():
            self.writer.add_scalar(k, float(v), global_step=int(step))

    def log_bev(self, maps: dict[str, np.ndarray], step: int) -> None:
        for name, m in maps.items():
            self.writer.add_image(f"bev/{name}", bev_to_rgb(m), global_step=int(step), dataformats="HWC")

    def log_eval_frame(self, frame: int, data) -> None:
        # Frames go to rerun; TensorBoard gets the BEV maps of the first frame only, apart from
        # the training steps' (log_train_frame).
        if frame == 0 and data.get("bev"):
            self.log_bev({f"eval_{k}": v for k, v in data["bev"].items()}, step=0)

    def log_train_frame(self, step: int, data) -> None:
        """The BEV maps of a training step (``engine/hooks.py:TrainVizHook``) as images at that step."""
        if data.get("bev"):
            self.log_bev(data["bev"], step=step)

    def log_hparams(self, hparams: dict[str, Any], metrics: dict[str, float]) -> None:
        clean = {k: _hparam_value(v) for k, v in hparams.items()}
        vals = {f"hparam/{k}": float(v) for k, v in metrics.items() if v is not None and np.isfinite(v)}
        # run_name="." keeps the hparams next to the scalars of this run (one row per run).
        self.writer.add_hparams(clean, vals, run_name=".")

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
