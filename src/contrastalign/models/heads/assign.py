"""Hungarian assignment of TransFusion's queries to GT boxes.

Cost of matching query i to GT j (TransFusion / BEVFusion, see ANCHORS.md):

    cls_weight * focal_class_cost + reg_weight * L1(normalised BEV centres) - iou_weight * IoU_3d

- ``focal_class_cost``: the focal loss of query i's logit for GT j's class when that class is
  the target, minus the focal loss when it is not (alpha 0.25, gamma 2);
- BEV centres are normalised by the grid extent to [0, 1];
- IoU is the exact rotated 3-D IoU (``geometry/iou.py``).
The matching minimises the summed cost with ``scipy.optimize.linear_sum_assignment``; each GT
gets at most one query and vice versa (``min(N, M)`` pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from contrastalign.geometry.grid import BEVGrid
from contrastalign.geometry.iou import rotated_iou_3d

__all__ = ["hungarian", "focal_class_cost", "bev_centre_l1_cost", "transfusion_cost", "Assignment", "assign"]

# A finite stand-in for non-finite costs, so that linear_sum_assignment never refuses a matrix.
_BAD_COST = 1e6


def hungarian(cost: Tensor) -> tuple[Tensor, Tensor]:
    """Minimum-cost one-to-one matching of an (N, M) cost matrix.

    Returns ``(rows, cols)``: (K,) int64 each, K = min(N, M), rows ascending; non-finite costs
    are treated as very large.
    """
    if cost.ndim != 2:
        raise ValueError(f"cost must be an (N, M) matrix, got shape {tuple(cost.shape)}")
    c = cost.detach().double().cpu().numpy()
    if c.size == 0:
        empty = torch.zeros(0, dtype=torch.long, device=cost.device)
        return empty, empty.clone()
    c = np.where(np.isfinite(c), c, _BAD_COST)
    rows, cols = linear_sum_assignment(c)
    return torch.as_tensor(rows, dtype=torch.long, device=cost.device), torch.as_tensor(
        cols, dtype=torch.long, device=cost.device
    )


def focal_class_cost(
    cls_logits: Tensor, gt_labels: Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> Tensor:
    """(N, C) logits, (M,) labels -> (N, M) focal classification cost (see the module docstring)."""
    p = torch.sigmoid(cls_logits)
    pos = -F.logsigmoid(cls_logits) * alpha * (1 - p).pow(gamma)
    neg = -F.logsigmoid(-cls_logits) * (1 - alpha) * p.pow(gamma)
    return (pos - neg)[:, gt_labels]


def bev_centre_l1_cost(pred_xy: Tensor, gt_xy: Tensor, grid: BEVGrid) -> Tensor:
    """(N, 2), (M, 2) metric BEV centres -> (N, M) L1 distance after normalising the grid extent to [0, 1]."""
    lo = pred_xy.new_tensor([grid.xbound[0], grid.ybound[0]])
    extent = pred_xy.new_tensor([grid.xbound[1] - grid.xbound[0], grid.ybound[1] - grid.ybound[0]])
    return torch.cdist((pred_xy - lo) / extent, (gt_xy.to(pred_xy.dtype) - lo) / extent, p=1)


def transfusion_cost(
    cls_logits: Tensor,
    pred_boxes: Tensor,
    gt_boxes: Tensor,
    gt_labels: Tensor,
    grid: BEVGrid,
    cls_weight: float = 0.15,
    reg_weight: float = 0.25,
    iou_weight: float = 0.25,
    alpha: float = 0.25,
    gamma: float = 2.0,
) -> Tensor:
    """(N, M) matching cost of N queries against M GT boxes (see the module docstring).

    Args:
        cls_logits: (N, C) class logits of the queries.
        pred_boxes: (N, >=7) decoded query boxes, LiDAR frame.
        gt_boxes: (M, >=7) GT boxes, LiDAR frame; gt_labels: (M,) int64.
    """
    cost = cls_weight * focal_class_cost(cls_logits.float(), gt_labels, alpha, gamma)
    cost = cost + reg_weight * bev_centre_l1_cost(pred_boxes[:, :2].float(), gt_boxes[:, :2].float(), grid)
    if iou_weight != 0:
        cost = cost - iou_weight * rotated_iou_3d(pred_boxes[:, :7].float(), gt_boxes[:, :7].float())
    return cost


@dataclass
class Assignment:
    """Matched pairs: query ``pred_idx[k]`` is assigned GT ``gt_idx[k]`` (both (K,) int64)."""

    pred_idx: Tensor
    gt_idx: Tensor


@torch.no_grad()
def assign(
    cls_logits: Tensor,
    pred_boxes: Tensor,
    gt_boxes: Tensor,
    gt_labels: Tensor,
    grid: BEVGrid,
    cls_weight: float = 0.15,
    reg_weight: float = 0.25,
    iou_weight: float = 0.25,
) -> Assignment:
    """Hungarian assignment of one sample's N queries to its M GT boxes (no gradient)."""
    if gt_boxes.shape[0] == 0 or cls_logits.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=cls_logits.device)
        return Assignment(empty, empty.clone())
    cost = transfusion_cost(
        cls_logits, pred_boxes, gt_boxes, gt_labels, grid, cls_weight, reg_weight, iou_weight
    )
    rows, cols = hungarian(cost)
    return Assignment(rows, cols)
