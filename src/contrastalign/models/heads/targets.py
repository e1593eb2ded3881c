"""Gaussian heatmap targets (CenterPoint / TransFusion).

Each GT box draws a 2-D Gaussian on its class's heatmap, centred on the cell that contains its
centre, with radius ``r = max(min_radius, int(gaussian_radius(l / cell_x, w / cell_y)))``,
sigma ``(2r + 1) / 6``, peak exactly 1; overlapping Gaussians are merged by maximum.

``gaussian_radius`` follows CornerNet's idea: the largest corner perturbation ``r`` (in cells)
for which a perturbed box still overlaps the GT with IoU >= ``overlap``, in three cases:
1. both corners shifted the same way: IoU = (l-r)(w-r) / (2lw - (l-r)(w-r));
2. both corners moved inwards:          IoU = (l-2r)(w-2r) / (lw);
3. both corners moved outwards:         IoU = lw / ((l+2r)(w+2r)).
Setting IoU = overlap gives three quadratics ``a r^2 - b r + c = 0``.

``rule="centerpoint"`` (the default) reproduces the anchors' code (CenterPoint, mmdet3d, and so
BEVFusion/TransFusion): it takes ``(b + sqrt(b^2 - 4ac)) / 2`` for every case, which is not the
root of the overlap condition. In terms of the true roots ``r1, r2, r3`` of the three cases it
equals ``min((l + w) - r1, 2 (l + w) - 4 r2, 4 overlap r3)`` (the other root of case 1, four times
the other root of case 2, and ``4 overlap`` times the root of case 3). ``rule="exact"`` returns
``min(r1, r2, r3)``, the radius the construction intends. At overlap 0.1 the anchor rule gives
slightly larger radii for most boxes (e.g. 4.32 vs 3.42 cells for a 10 x 10-cell box).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.coder import BoxCoder

__all__ = [
    "gaussian_radius",
    "gaussian_kernel",
    "draw_gaussian",
    "HeatmapTargets",
    "heatmap_targets",
    "batch_heatmap_targets",
    "RADIUS_RULES",
]

RADIUS_RULES = ("centerpoint", "exact")


def gaussian_radius(length: Tensor, width: Tensor, overlap: float = 0.1, rule: str = "centerpoint") -> Tensor:
    """Heatmap radius (cells, float) of boxes of ``length`` x ``width`` cells; see the module docstring.

    Args:
        length, width: (...) box sizes in cells (any broadcastable shapes).
        overlap: the IoU that a perturbed box must keep (CenterPoint / TransFusion: 0.1).
        rule: "centerpoint" (the anchors' formula) or "exact" (the roots of the overlap conditions).
    """
    if not 0.0 < overlap < 1.0:
        raise ValueError(f"gaussian overlap must lie in (0, 1), got {overlap}")
    if rule not in RADIUS_RULES:
        raise ValueError(f"gaussian radius rule must be one of {RADIUS_RULES}, got {rule!r}")
    l = torch.as_tensor(length, dtype=torch.float64)
    w = torch.as_tensor(width, dtype=torch.float64)
    o = float(overlap)
    s, p = l + w, l * w
    # Case 1: r^2 - (l + w) r + lw (1 - o) / (1 + o) = 0.
    sq1 = torch.sqrt(s**2 - 4 * p * (1 - o) / (1 + o))
    # Case 2: 4 r^2 - 2 (l + w) r + (1 - o) lw = 0.
    sq2 = torch.sqrt((2 * s) ** 2 - 16 * (1 - o) * p)
    # Case 3: 4 o r^2 + 2 o (l + w) r - (1 - o) lw = 0.
    sq3 = torch.sqrt((2 * o * s) ** 2 + 16 * o * (1 - o) * p)
    if rule == "centerpoint":
        r1, r2, r3 = (s + sq1) / 2, (2 * s + sq2) / 2, (-2 * o * s + sq3) / 2
    else:
        r1, r2, r3 = (s - sq1) / 2, (2 * s - sq2) / 8, (-2 * o * s + sq3) / (8 * o)
    return torch.minimum(torch.minimum(r1, r2), r3)


def gaussian_kernel(radius: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """(2r + 1, 2r + 1) Gaussian with sigma (2r + 1) / 6 and centre value exactly 1.

    Values below ``eps * max`` are set to 0, as CenterPoint does, so the tails are exactly 0.
    """
    sigma = (2 * radius + 1) / 6
    d = torch.arange(-radius, radius + 1, dtype=torch.float64, device=device)
    g = torch.exp(-(d[:, None] ** 2 + d[None, :] ** 2) / (2 * sigma * sigma))
    g = torch.where(g < torch.finfo(torch.float64).eps * g.max(), torch.zeros_like(g), g)
    return g.to(dtype)


def draw_gaussian(heatmap: Tensor, col: int, row: int, radius: int) -> Tensor:
    """Max-merge a Gaussian of ``radius`` cells centred at (row, col) into ``heatmap`` (H, W), in place.

    Parts outside the map are clipped; returns ``heatmap``.
    """
    H, W = heatmap.shape
    g = gaussian_kernel(radius, heatmap.dtype, heatmap.device)
    left, right = min(col, radius), min(W - col, radius + 1)
    top, bottom = min(row, radius), min(H - row, radius + 1)
    if left + right <= 0 or top + bottom <= 0:
        return heatmap
    patch = heatmap[row - top : row + bottom, col - left : col + right]
    patch.copy_(torch.maximum(patch, g[radius - top : radius + bottom, radius - left : radius + right]))
    return heatmap


@dataclass
class HeatmapTargets:
    """Targets of one sample on a BEV grid.

    heatmap: (num_classes, H, W) Gaussian targets, peaks exactly 1.
    keep: (M',) int64 indices of the boxes whose centre lies on the grid (the only ones drawn).
    cells: (M', 2) int64 (col, row) of the cell containing each kept box's centre.
    radius: (M',) int64 radius (cells) used for each kept box.
    """

    heatmap: Tensor
    keep: Tensor
    cells: Tensor
    radius: Tensor


def heatmap_targets(
    boxes: Tensor,
    labels: Tensor,
    grid: BEVGrid,
    num_classes: int,
    overlap: float = 0.1,
    min_radius: int = 2,
    rule: str = "centerpoint",
) -> HeatmapTargets:
    """Gaussian heatmap targets of one sample.

    Args:
        boxes: (M, >=7) LiDAR-frame boxes ``(x, y, z, l, w, h, yaw, ...)``.
        labels: (M,) int64 class ids in [0, num_classes).
        grid: the BEV grid of the heatmap.
        num_classes: heatmap channels.
        overlap, rule: see ``gaussian_radius``; min_radius: lower bound on the radius (cells).
    """
    if boxes.ndim != 2 or boxes.shape[1] < 7 or labels.shape != boxes.shape[:1]:
        raise ValueError(
            f"gt_boxes must be (M, >=7) with gt_labels (M,), got {tuple(boxes.shape)} and {tuple(labels.shape)}"
        )
    if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= num_classes):
        raise ValueError(
            f"gt_labels must lie in [0, {num_classes}), got range [{int(labels.min())}, {int(labels.max())}]"
        )
    heatmap = boxes.new_zeros(num_classes, grid.H, grid.W, dtype=torch.float32)
    cells = BoxCoder(grid).containing_cell(boxes[:, :2].double())
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < grid.W) & (cells[:, 1] >= 0) & (cells[:, 1] < grid.H)
    keep = inside.nonzero().squeeze(1)
    cells = cells[keep]
    radius_f = gaussian_radius(
        boxes[keep, 3].double() / grid.dx, boxes[keep, 4].double() / grid.dy, overlap, rule
    )
    radius = torch.clamp(radius_f.floor().long(), min=int(min_radius))
    for (c, r), rad, lab in zip(cells.tolist(), radius.tolist(), labels[keep].tolist()):
        draw_gaussian(heatmap[lab], c, r, rad)
    return HeatmapTargets(
        heatmap=heatmap, keep=keep.to(boxes.device), cells=cells.to(boxes.device), radius=radius
    )


def batch_heatmap_targets(
    gt_boxes: list[Tensor],
    gt_labels: list[Tensor],
    grid: BEVGrid,
    num_classes: int,
    device: torch.device,
    overlap: float = 0.1,
    min_radius: int = 2,
    rule: str = "centerpoint",
) -> tuple[Tensor, list[HeatmapTargets]]:
    """Targets of a batch: ((B, num_classes, H, W) heatmap on ``device``, per-sample ``HeatmapTargets``).

    ``gt_boxes``/``gt_labels`` are ``Batch.gt_boxes``/``Batch.gt_labels`` (lists of (M_i, 9), (M_i,)).
    """
    per_sample = []
    for i, (boxes, labels) in enumerate(zip(gt_boxes, gt_labels)):
        try:
            t = heatmap_targets(
                boxes.to(device), labels.to(device), grid, num_classes, overlap, min_radius, rule
            )
        except ValueError as e:
            raise ValueError(f"batch sample {i}: {e}") from e
        per_sample.append(t)
    if not per_sample:
        raise ValueError("the batch has no gt_boxes entries; collate gives one (M_i, 9) tensor per sample")
    return torch.stack([t.heatmap for t in per_sample]), per_sample
