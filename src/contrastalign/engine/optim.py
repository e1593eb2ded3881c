"""The paper's optimiser recipe: AdamW with a one-cycle learning-rate schedule.

ContrastAlign (Implementation Details): "Adam ... one-cycle learning rate policy, maximum learning
rate 0.001, weight decay 0.01" (AdamW, as BEVFusion/mmdet3d use). The one-cycle shape follows
mmdet3d's cyclic policy: 40% warm-up from max_lr / 10, then cosine annealing to max_lr * 1e-4.
"""

from __future__ import annotations

import torch

__all__ = ["build_optimizer", "build_scheduler"]


def build_optimizer(
    model: torch.nn.Module, lr: float, weight_decay: float, betas=(0.9, 0.99)
) -> torch.optim.Optimizer:
    """AdamW; no weight decay on norms and biases (1-D parameters)."""
    decay, no_decay = [], []
    for p in model.parameters():
        if p.requires_grad:
            (no_decay if p.ndim <= 1 else decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=betas)


def build_scheduler(
    optimizer: torch.optim.Optimizer,
    max_lr: float,
    total_steps: int,
    pct_start: float = 0.4,
    div_factor: float = 10.0,
    final_div_factor: float = 1e3,
) -> torch.optim.lr_scheduler.OneCycleLR:
    return torch.optim.lr_scheduler.OneCycleLR(
        optimizer,
        max_lr=max_lr,
        total_steps=max(1, int(total_steps)),
        pct_start=pct_start,
        div_factor=div_factor,
        final_div_factor=final_div_factor,
        anneal_strategy="cos",
        cycle_momentum=False,
    )
