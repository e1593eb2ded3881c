"""Typed outputs passed between model parts (see docs/architecture.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["ViewTransformOutput", "FusionOutput", "Detections"]


@dataclass
class ViewTransformOutput:
    """Camera BEV from a view transform.

    bev: (B, C_cam, H, W) on the output BEV grid (rows = y, columns = x).
    depth: (B, 6, D, h, w) depth probabilities per feature pixel (None if not computed).
    losses: named, already-weighted auxiliary losses (e.g. depth supervision); empty in eval.
    """

    bev: torch.Tensor
    depth: torch.Tensor | None = None
    losses: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class FusionOutput:
    """Fused BEV from a fusion module.

    bev: (B, C_fused, H, W).
    losses: named, already-weighted auxiliary losses (empty in eval).
    viz: visualisation data for the loggers (e.g. ContrastAlign instance matches), per sample.
    stats: named scalar diagnostics of this forward (floats, no graph; e.g. the contrastive
        loss's positive count and margin), logged by the trainer beside the losses.
    """

    bev: torch.Tensor
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    viz: dict = field(default_factory=dict)
    stats: dict[str, float] = field(default_factory=dict)


@dataclass
class Detections:
    """Detections of one sample, LiDAR frame.

    boxes: (M, 9) ``(x, y, z, l, w, h, yaw, vx, vy)``; scores: (M,); labels: (M,) int64 class ids.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor

    def numpy(self) -> dict:
        return {
            "boxes": self.boxes.detach().cpu().double().numpy(),
            "scores": self.scores.detach().cpu().double().numpy(),
            "labels": self.labels.detach().cpu().long().numpy(),
        }
