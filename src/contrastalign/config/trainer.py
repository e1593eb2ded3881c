"""Schema of the ``trainer/`` group: the optimisation, the run's threads, checkpoints and starts."""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore

from contrastalign.config.choices import Autocast, InitFuser


@dataclass
class TrainerConfig:
    max_steps: int = 2000
    batch_size: int = 2  # per rank
    num_workers: int = 1
    # The paper: Adam(W), one-cycle policy, max lr 1e-3, weight decay 0.01.
    lr: float = 1e-3
    weight_decay: float = 0.01
    pct_start: float = 0.4
    div_factor: float = 10.0
    final_div_factor: float = 1e3
    grad_clip: float = 35.0  # BEVFusion
    # none | bf16 | fp16 (with a GradScaler) | auto (bf16 where the hardware has it natively,
    # engine/levers.py)
    autocast: Autocast = Autocast.none
    # Speed levers (engine/levers.py, docs/performance.md): NHWC convolution stacks, and
    # torch.compile (inductor) of the static-shape stacks.
    channels_last: bool = False
    compile: bool = False
    deterministic: bool = False
    threads: int = 0  # torch threads per process; 0 = leave torch's default
    checkpoint_every: int = 200
    eval_every: int = 0  # periodic clean evaluation on eval_samples val samples; 0 = off
    eval_samples: int = 32
    log_every: int = 10
    # null | "auto" (this run's checkpoints/last.pt if present) | a path to a checkpoint.
    resume: str | None = None
    # null | a checkpoint whose model weights initialise this run's model before step 0
    # (BEVFusion's load_from: fusion starts from a LiDAR-only checkpoint). Tensors matching by
    # name and shape are copied; the rest keep their fresh init. A resume takes precedence.
    init_from: str | None = None
    # How the fuser's first conv starts when init_from leaves it fresh (its input gains the
    # camera channels): "fresh" keeps the random init (mmcv's non-strict load_from, BEVFusion's
    # recipe); "lidar" copies a lidar_only checkpoint's conv into the LiDAR input channels and
    # zeroes the rest, so the fused model starts as the LiDAR-only one (docs/methods.md).
    init_fuser: InitFuser = InitFuser.fresh
    # null | a checkpoint of a model with a camera (e.g. fusion=camera_only) whose camera branch
    # (image encoder, view transform) replaces this run's before step 0, after init_from; it must
    # fit exactly. BEVFusion starts its camera backbone from pretrained weights. A resume takes
    # precedence.
    init_camera_from: str | None = None
    progress: bool = True


def register(cs: ConfigStore) -> None:
    cs.store(group="trainer", name="default_schema", node=TrainerConfig)
