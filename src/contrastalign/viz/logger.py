"""One small logger interface; TensorBoard and rerun sit behind it.

The trainer and the evaluation call only these methods; ``MultiLogger`` fans out to several.
Every method is a no-op on non-zero ranks (the engine only builds loggers on rank 0).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

__all__ = ["Logger", "MultiLogger", "EvalFrame"]


class EvalFrame(dict):
    """What the evaluation hands a logger for one frame (NumPy values, LiDAR frame):

    ``points`` (N, 5); ``images`` (6, H, W, 3) uint8; ``intrinsics`` (6, 3, 3); ``cam2lidar``
    (6, 4, 4) as the model was told; ``post_rot`` (6, 3, 3); ``post_trans`` (6, 3); ``lidar_aug``
    (4, 4); ``gt_boxes`` (M, 9); ``gt_labels`` (M,); ``pred_boxes`` (K, 9); ``pred_scores`` (K,);
    ``pred_labels`` (K,); ``bev`` dict name -> (C, H, W) or (H, W); ``instances`` (optional) the
    fusion's viz dict for this sample; ``setting`` the noise setting name; ``timestamp`` the
    sample's ``Sample.timestamp`` (µs).
    """


class Logger(Protocol):
    def log_scalars(self, scalars: dict[str, float], step: int) -> None: ...

    def log_bev(self, maps: dict[str, np.ndarray], step: int) -> None: ...

    def log_eval_frame(self, frame: int, data: EvalFrame) -> None: ...

    def log_train_frame(self, step: int, data: dict) -> None: ...

    def log_hparams(self, hparams: dict[str, Any], metrics: dict[str, float]) -> None: ...

    def close(self) -> None: ...


class MultiLogger:
    def __init__(self, loggers: list[Logger]):
        self.loggers = list(loggers)

    def log_scalars(self, scalars, step):
        for lg in self.loggers:
            lg.log_scalars(scalars, step)

    def log_bev(self, maps, step):
        for lg in self.loggers:
            lg.log_bev(maps, step)

    def log_eval_frame(self, frame, data):
        for lg in self.loggers:
            lg.log_eval_frame(frame, data)

    def log_train_frame(self, step, data):
        for lg in self.loggers:
            lg.log_train_frame(step, data)

    def log_hparams(self, hparams, metrics):
        for lg in self.loggers:
            lg.log_hparams(hparams, metrics)

    def close(self):
        for lg in self.loggers:
            lg.close()
