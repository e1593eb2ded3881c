"""Detection losses (sums; the heads divide by their normaliser and apply their weight).

All take logits, not probabilities, and compute ``log p`` / ``log(1 - p)`` with ``logsigmoid``
so that confident predictions neither overflow nor produce NaN gradients.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["gaussian_focal_loss", "sigmoid_focal_loss", "weighted_l1_loss"]


def gaussian_focal_loss(logits: Tensor, target: Tensor, alpha: float = 2.0, gamma: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss on a Gaussian heatmap, summed.

    With ``p = sigmoid(logits)`` and ``t = target``:
    ``-log(p) (1 - p)^alpha`` where ``t == 1`` (the peaks), and
    ``-log(1 - p) p^alpha (1 - t)^gamma`` elsewhere. Divide by the number of peaks (at least 1).

    Args:
        logits, target: the same shape, e.g. (B, num_classes, H, W); target in [0, 1].
    """
    if logits.shape != target.shape:
        raise ValueError(
            f"heatmap logits {tuple(logits.shape)} and targets {tuple(target.shape)} differ in shape"
        )
    p = torch.sigmoid(logits)
    pos = target.eq(1)
    pos_loss = -F.logsigmoid(logits) * (1 - p).pow(alpha)
    neg_loss = -F.logsigmoid(-logits) * p.pow(alpha) * (1 - target).pow(gamma)
    return torch.where(pos, pos_loss, neg_loss).sum()


def sigmoid_focal_loss(logits: Tensor, target: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """RetinaNet's sigmoid focal loss, summed over all elements.

    ``-alpha_t (1 - p_t)^gamma log(p_t)`` with ``p_t = p`` and ``alpha_t = alpha`` where
    ``target == 1``, ``p_t = 1 - p`` and ``alpha_t = 1 - alpha`` where ``target == 0``.

    Args:
        logits: (..., num_classes); target: the same shape, one-hot in {0, 1} (all zeros = background).
    """
    if logits.shape != target.shape:
        raise ValueError(
            f"class logits {tuple(logits.shape)} and targets {tuple(target.shape)} differ in shape"
        )
    t = target.to(logits.dtype)
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, t, reduction="none")
    p_t = p * t + (1 - p) * (1 - t)
    alpha_t = alpha * t + (1 - alpha) * (1 - t)
    return (alpha_t * (1 - p_t).pow(gamma) * ce).sum()


def weighted_l1_loss(
    pred: Tensor, target: Tensor, code_weights: Sequence[float] | Tensor, weights: Tensor | None = None
) -> Tensor:
    """``sum_i w_i sum_k c_k |pred_ik - target_ik|`` over finite targets, summed.

    Non-finite targets (e.g. NaN velocities) contribute nothing, and give no NaN gradient.

    Args:
        pred, target: (..., D) box codes.
        code_weights: (D,) per-code weights (TransFusion: [1] * 8 + [0.2, 0.2]).
        weights: (...) per-row weights (e.g. 1 for positives, 0 elsewhere), or None for all 1.
    """
    if pred.shape != target.shape:
        raise ValueError(
            f"box predictions {tuple(pred.shape)} and targets {tuple(target.shape)} differ in shape"
        )
    cw = torch.as_tensor(code_weights, dtype=pred.dtype, device=pred.device)
    if cw.shape != pred.shape[-1:]:
        raise ValueError(
            f"code_weights has {cw.numel()} entries but box codes have {pred.shape[-1]}; give one per code"
        )
    valid = torch.isfinite(target)
    diff = torch.where(
        valid, pred - torch.where(valid, target, torch.zeros_like(target)), torch.zeros_like(pred)
    )
    per_elem = diff.abs() * cw
    if weights is not None:
        per_elem = per_elem * weights.to(pred.dtype).unsqueeze(-1)
    return per_elem.sum()
