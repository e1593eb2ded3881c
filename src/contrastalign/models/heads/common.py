"""Pieces every head shares: max-pool peak extraction (no NMS), detection selection, the
heatmap's prior bias, grid checks and the conv-BN-ReLU block.

``topk_peaks`` serves the CenterPoint head's decoding, TransFusion's query init and
ContrastAlign's L-/C-Instance proposal heads: keeping only cells equal to the max-pool of their
neighbourhood replaces NMS ("stacked max-pool peak selection"; a stack of n 3x3 pools equals one
(2n + 1) x (2n + 1) kernel).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.types import Detections

__all__ = [
    "HEATMAP_INIT_BIAS",
    "topk_peaks",
    "select_detections",
    "check_bev_size",
    "check_decoder_fits",
    "conv_bn_relu",
]

# CenterNet / CenterPoint heatmap bias: sigmoid(-2.19) = 0.1, the prior probability of an object.
HEATMAP_INIT_BIAS = -2.19


def topk_peaks(
    heatmap: Tensor, k: int, kernel: int | Sequence[int] = 3
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The ``k`` highest local maxima of a heatmap, over all classes and cells.

    A cell is a local maximum of class c when it equals the max-pool (stride 1, ``kernel[c]``,
    odd) of class c's map around it; kernel 1 keeps every cell. Other cells score 0, so with
    fewer than k peaks the remaining picks are zero-score cells.

    Args:
        heatmap: (B, C, H, W) scores (e.g. sigmoid probabilities), rows = y, columns = x.
        k: number of peaks per sample (clipped to C * H * W).
        kernel: one odd int for every class, or one per class.

    Returns:
        ``(scores, classes, rows, cols)``, each (B, k'), sorted by descending score.
    """
    if heatmap.ndim != 4:
        raise ValueError(f"heatmap must be (B, C, H, W), got {tuple(heatmap.shape)}")
    B, C, H, W = heatmap.shape
    kernels = [int(kernel)] * C if isinstance(kernel, int) else [int(v) for v in kernel]
    if len(kernels) != C or any(v < 1 or v % 2 == 0 for v in kernels):
        raise ValueError(f"peak kernel must be one odd size >= 1 or one per class ({C}), got {kernel}")
    local_max = torch.empty_like(heatmap)
    for size in set(kernels):
        idx = [c for c, v in enumerate(kernels) if v == size]
        maps = heatmap[:, idx]
        local_max[:, idx] = maps if size == 1 else F.max_pool2d(maps, size, stride=1, padding=size // 2)
    peaks = torch.where(heatmap == local_max, heatmap, torch.zeros_like(heatmap))
    k = min(int(k), C * H * W)
    scores, flat = peaks.reshape(B, -1).topk(k, dim=1)
    classes = torch.div(flat, H * W, rounding_mode="floor")
    cell = flat % (H * W)
    return scores, classes, torch.div(cell, W, rounding_mode="floor"), cell % W


def select_detections(
    boxes: Tensor, scores: Tensor, labels: Tensor, score_threshold: float, max_boxes: int
) -> Detections:
    """One sample's ``Detections``: boxes scoring above ``score_threshold``, best ``max_boxes`` first.

    Args: boxes (N, 9) LiDAR frame, scores (N,), labels (N,) int64.
    """
    keep = (scores > score_threshold).nonzero().squeeze(1)
    order = scores[keep].argsort(descending=True)[: int(max_boxes)]
    keep = keep[order]
    return Detections(boxes=boxes[keep], scores=scores[keep], labels=labels[keep].long())


def check_decoder_fits(decoder: nn.Module | None, grid: BEVGrid, who: str) -> None:
    """Fail at construction, not at the first forward, when the decoder's stride does not divide the grid."""
    if decoder is not None and (grid.H % decoder.max_stride or grid.W % decoder.max_stride):
        raise ValueError(
            f"{who}: the BEV grid ({grid.H} x {grid.W}) is not divisible by the decoder's stride "
            f"{decoder.max_stride}; change head.decoder.layer_strides or the grid"
        )


def check_bev_size(x: Tensor, grid: BEVGrid, who: str) -> None:
    if tuple(x.shape[-2:]) != (grid.H, grid.W):
        raise ValueError(
            f"{who} got a BEV of {tuple(x.shape[-2:])} but its grid (xbound {list(grid.xbound)}, ybound "
            f"{list(grid.ybound)}) is {grid.H} x {grid.W}; set head.xbound/ybound to the fused BEV's grid"
        )


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )
