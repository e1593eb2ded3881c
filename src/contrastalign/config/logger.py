"""Schema of the ``logger/`` group: TensorBoard, the rerun recording and training visualisation."""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore


@dataclass
class LoggerConfig:
    tensorboard: bool = True
    rerun: bool = True
    # Evaluation frames written to the recording (points, images, boxes, BEV maps, instances).
    rerun_frames: int = 4
    # Every this many training steps (and at step 1), the batch's first sample as the model saw
    # it: BEV maps to both loggers, instances and matches to rerun's step timeline; 0 = off.
    viz_every: int = 0


def register(cs: ConfigStore) -> None:
    cs.store(group="logger", name="default_schema", node=LoggerConfig)
    cs.store(group="logger", name="none_schema", node=LoggerConfig)
