"""The alignment stage: the first step of ``FusionDetector.forward`` (``align=none|edges``).

A stage reads the batch as told (calibration, timestamps, images, points, the ego's motion),
estimates each sample's calibration (and camera time offset), and returns the batch with
``cam2lidar`` replaced by the estimate, so that everything downstream (LSS, DepthLSS, GraphBEV's
LocalAlign, the depth loss, every fuser) projects with it, without retraining. It never reads
``Batch.true_cam2lidar`` or ``Batch.true_cam_lag`` (``AlignFrame.from_batch``).

``align=edges`` runs at inference only by default (``run_in_training=false``): it needs no
training, the training data are aligned unless a misalignment augmentation is asked for, and on
2 CPU cores it would add its cost to every step. With a training-time misalignment recipe,
``align.run_in_training=true`` trains the detector on what the stage will hand it at inference.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from contrastalign.models.align.edges import EdgeAligner
from contrastalign.models.align.types import AlignFrame, AlignmentEstimate

__all__ = ["AlignOutput", "AlignStage", "EstimatorStage", "NoAlign", "EdgeAlign"]


@dataclass
class AlignOutput:
    """The stage's estimate for a batch of B samples and C cameras.

    cam2lidar: (B, C, 4, 4) the calibration handed downstream (the batch's dtype and device).
    lag_s: (B,) the estimated camera time offset (s), 0 where none.
    confidence: (B, C) per camera, in [0, 1] (``AlignmentEstimate.confidence``).
    estimates: the per-sample ``AlignmentEstimate`` (NumPy; scores, corrections, warnings).
    """

    cam2lidar: torch.Tensor
    lag_s: torch.Tensor
    confidence: torch.Tensor
    estimates: list[AlignmentEstimate] = field(default_factory=list)


class AlignStage(nn.Module):
    """Base of the stages: ``forward(batch) -> (batch, AlignOutput | None)``, and
    ``estimate(frame) -> AlignmentEstimate`` for one ``AlignFrame``."""

    run_in_training = False

    def active(self) -> bool:
        return not self.training or self.run_in_training


class NoAlign(AlignStage):
    """``align=none``: the told calibration, untouched (every result before this stage)."""

    def forward(self, batch):
        return batch, None

    def estimate(self, frame: AlignFrame) -> AlignmentEstimate:
        """The told calibration, with confidence 0 (nothing was estimated)."""
        C = frame.num_cameras
        return AlignmentEstimate(
            cam2lidar=frame.cam2lidar.copy(),
            told=frame.cam2lidar.copy(),
            lag_s=0.0,
            confidence=np.zeros(C),
            accepted=np.zeros(C, bool),
            correction=np.zeros((C, 6)),
            structure="not estimated",
        )


def batch_output(batch, estimates: list[AlignmentEstimate]) -> tuple[object, AlignOutput]:
    """The batch with each sample's estimated ``cam2lidar``, and the stage's output."""
    like = batch.cam2lidar
    cam2lidar = torch.from_numpy(np.stack([e.cam2lidar for e in estimates])).to(like.device, like.dtype)
    out = AlignOutput(
        cam2lidar=cam2lidar,
        lag_s=torch.tensor([e.lag_s for e in estimates], dtype=like.dtype, device=like.device),
        confidence=torch.from_numpy(np.stack([e.confidence for e in estimates])).to(like.device, like.dtype),
        estimates=estimates,
    )
    return dataclasses.replace(batch, cam2lidar=cam2lidar), out


class EstimatorStage(AlignStage):
    """A stage that runs a per-frame estimator (``aligner_class``) on every sample of a batch, in
    NumPy on the CPU whatever the device.

    Args:
        run_in_training: also align the training batches (see the module docstring).
        **kwargs: the estimator's arguments (its docstring; the ``align.*`` config keys).
    """

    aligner_class: type

    def __init__(self, run_in_training: bool = False, **kwargs) -> None:
        super().__init__()
        self.run_in_training = bool(run_in_training)
        self.aligner = self.aligner_class(**kwargs)

    def estimate(self, frame: AlignFrame) -> AlignmentEstimate:
        return self.aligner.estimate(frame)

    @torch.no_grad()
    def forward(self, batch):
        if not self.active():
            return batch, None
        estimates = [self.estimate(AlignFrame.from_batch(batch, i)) for i in range(batch.batch_size)]
        return batch_output(batch, estimates)


class EdgeAlign(EstimatorStage):
    """``align=edges``: ``EdgeAligner`` on every sample (``EstimatorStage``; its arguments are
    ``run_in_training`` and ``EdgeAligner``'s)."""

    aligner_class = EdgeAligner
