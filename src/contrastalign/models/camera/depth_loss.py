"""BEVDepth-style depth supervision of an LSS depth distribution from projected LiDAR points.

Per feature pixel, the nearest LiDAR point that falls on it gives a one-hot target over the
frustum depth bins; the loss is binary cross-entropy of the predicted distribution against it,
summed over bins and averaged over the pixels that have a target (BEVDepth's
``get_depth_loss``). Pixels without a point contribute nothing.

Pixel conventions match the frustum (``lss.make_frustum``): pixel centres at integer
coordinates, so image pixel ``round(u)`` and feature pixel ``round(u (w - 1) / (W_img - 1))``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

__all__ = ["depth_targets", "depth_bce_loss", "feature_pixel_index"]


def feature_pixel_index(
    uv: torch.Tensor, image_hw: tuple[int, int], feature_hw: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 2) augmented pixels -> (col, row) int64 feature pixels and an on-image mask.

    A point is on the image when its nearest image pixel ``round(u), round(v)`` exists; its
    feature pixel is the nearest frustum column/row (``linspace(0, W_img - 1, w)``).
    """
    H_img, W_img = image_hw
    h, w = feature_hw
    u, v = uv[..., 0], uv[..., 1]
    on_image = (
        torch.isfinite(u)
        & torch.isfinite(v)
        & (u >= -0.5)
        & (u < W_img - 0.5)
        & (v >= -0.5)
        & (v < H_img - 0.5)
    )
    su = (w - 1) / max(W_img - 1, 1)
    sv = (h - 1) / max(H_img - 1, 1)
    u = torch.where(on_image, u, torch.zeros_like(u))
    v = torch.where(on_image, v, torch.zeros_like(v))
    col = torch.floor(u * su + 0.5).long().clamp_(0, w - 1)
    row = torch.floor(v * sv + 0.5).long().clamp_(0, h - 1)
    return col, row, on_image


def depth_targets(
    uv: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    image_hw: tuple[int, int],
    feature_hw: tuple[int, int],
    dbound: Sequence[float],
) -> torch.Tensor:
    """Nearest-LiDAR-depth bin per feature pixel.

    Args:
        uv: (B, N, P, 2) augmented pixels of the LiDAR points in each camera.
        depth: (B, N, P) camera depths (metres).
        valid: (B, N, P) bool, real points in front of the camera.
        image_hw, feature_hw: image and feature sizes.
        dbound: [min, max, step]; bin k is the frustum depth ``min + k step``.

    Returns:
        (B*N, h, w) int64: the index of the frustum depth nearest to the nearest point's depth,
        or -1 where no point falls on the pixel or its depth lies outside the bins.
    """
    B, N, P = depth.shape
    h, w = feature_hw
    dmin, dmax, step = (float(x) for x in dbound)
    D = int(torch.arange(dmin, dmax, step, dtype=torch.float64).numel())
    col, row, on_image = feature_pixel_index(uv, image_hw, feature_hw)
    keep = valid & on_image
    cam = torch.arange(B * N, device=depth.device).view(B, N, 1).expand(B, N, P)
    flat = (cam * h + row) * w + col
    nearest = torch.full((B * N * h * w,), float("inf"), dtype=depth.dtype, device=depth.device)
    nearest = nearest.scatter_reduce(0, flat[keep], depth[keep], reduce="amin", include_self=True)
    k = torch.floor((nearest - dmin) / step + 0.5)
    ok = torch.isfinite(k) & (k >= 0) & (k < D)
    target = torch.where(ok, k, torch.full_like(k, -1)).long()
    return target.view(B * N, h, w)


def depth_bce_loss(probs: torch.Tensor, target: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Binary cross-entropy of depth probabilities against one-hot bins.

    Args:
        probs: (B*N, D, h, w) depth probabilities (softmax over D).
        target: (B*N, h, w) int64 bins, -1 = no target (``depth_targets``).

    Returns:
        scalar: BCE summed over D and averaged over pixels with a target; 0 (still attached
        to ``probs``' graph) when no pixel has one.
    """
    if probs.ndim != 4 or target.shape != (probs.shape[0], *probs.shape[2:]):
        raise ValueError(
            f"depth_bce_loss: probs must be (B*N, D, h, w) and target (B*N, h, w), "
            f"got {tuple(probs.shape)} and {tuple(target.shape)}"
        )
    mask = target >= 0
    if not bool(mask.any()):
        return probs.sum() * 0.0
    D = probs.shape[1]
    p = probs.permute(0, 2, 3, 1)[mask].float().clamp(eps, 1 - eps)  # (M, D)
    onehot = F.one_hot(target[mask], D).to(p.dtype)
    # BCE is not autocast-safe on CUDA; the inputs are float32 already.
    with torch.autocast(device_type=p.device.type, enabled=False):
        return F.binary_cross_entropy(p, onehot, reduction="sum") / mask.sum()
