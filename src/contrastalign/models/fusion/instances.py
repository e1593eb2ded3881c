"""L-Instance and C-Instance: proposal heads on the LiDAR and camera BEVs, and RoI features.

ContrastAlign (Section 4.2): "For the camera BEV features, we follow BEVDet, employ CenterPoint
Head to generate proposals P_C ... we adopt multiple stacked max pool layers for sparse max
pooling ... aiming to avoid using NMS." Each proposal has a position, height, size, yaw, a
score and a label. "We select its positions and sample points at the center of each boundary
line of the bounding box. Each proposal generates a set of sampling points [c, c_up, c_down,
c_left, c_right] ... formed by concatenating all sampling features" -> (N, 5 x C).

- ``ProposalHead``: a CenterPoint-style dense heatmap + box-code head (``heads/centerpoint.py``
  without a decoder) whose top-N local maxima are the proposals (``topk_peaks``; a (2n+1)-kernel
  equals n stacked 3x3 max-pools).
- ``roi_sample_points`` / ``sample_roi_features``: the 5 bilinear samples per proposal.
- ``splat_instances``: writes per-instance vectors into a BEV tensor at each box's footprint
  (an oriented Gaussian), used by InstanceFusion and by ``instances_only``.

Shapes: B samples, N proposals per sample (padded, with a validity mask), C BEV channels,
(H, W) the BEV grid (rows = y, columns = x; ``geometry/grid.py``). Boxes are
``(x, y, z, l, w, h, yaw, vx, vy)`` in the (augmented) LiDAR frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.centerpoint import CenterPointHead, topk_peaks

__all__ = [
    "Proposals",
    "ProposalHead",
    "roi_sample_points",
    "sample_roi_features",
    "RoIEmbedding",
    "splat_instances",
    "pad_proposals",
]


@dataclass
class Proposals:
    """Padded proposals of a batch.

    boxes: (B, N, 9); scores: (B, N); labels: (B, N) int64; valid: (B, N) bool;
    from_gt: (B, N) bool, True for GT RoIs added in training.
    """

    boxes: Tensor
    scores: Tensor
    labels: Tensor
    valid: Tensor
    from_gt: Tensor

    @property
    def num(self) -> int:
        return int(self.boxes.shape[1])


class ProposalHead(nn.Module):
    """CenterPoint-style proposal head on one modality's BEV (no decoder).

    Proposals are the top-N local maxima of the class-wise maximum of the heatmap (a proposal
    is an RoI, its class is the arg-max class): one peak search instead of one per class.

    Args:
        in_channels: channels of the BEV it reads.
        xbound, ybound: the BEV grid.
        num_proposals: top-N peaks kept per sample.
        peak_kernel: max-pool size for peak selection (5 = two stacked 3x3 pools).
        shared_channels, head_channels: widths of the CenterPoint branches.
        stride: the head runs on the BEV average-pooled by this factor (its box codes keep
            sub-cell offsets, so proposals stay continuous); 1 = full resolution.
        loss_heatmap_weight, loss_bbox_weight: weights of its focal and L1 losses.
    """

    def __init__(
        self,
        in_channels: int,
        xbound: Sequence[float],
        ybound: Sequence[float],
        num_classes: int = 10,
        num_proposals: int = 200,
        peak_kernel: int = 5,
        shared_channels: int = 64,
        head_channels: int = 64,
        stride: int = 1,
        loss_heatmap_weight: float = 1.0,
        loss_bbox_weight: float = 0.25,
    ):
        super().__init__()
        self.stride = int(stride)
        if self.stride < 1:
            raise ValueError(f"proposal stride must be >= 1, got {stride}")
        grid = BEVGrid.from_bounds(xbound, ybound).downsample(self.stride)
        self.head = CenterPointHead(
            in_channels,
            grid.xbound,
            grid.ybound,
            num_classes=num_classes,
            decoder=None,
            shared_channels=shared_channels,
            head_channels=head_channels,
            peak_kernel=peak_kernel,
            num_peaks=num_proposals,
            score_threshold=-1.0,
            max_boxes=num_proposals,
            loss_heatmap_weight=loss_heatmap_weight,
            loss_bbox_weight=loss_bbox_weight,
        )
        self.num_proposals = int(num_proposals)
        self.peak_kernel = int(peak_kernel)

    def forward(self, bev: Tensor) -> dict[str, Tensor]:
        if self.stride > 1:
            bev = F.avg_pool2d(bev, self.stride)
        return self.head(bev)

    def loss(self, preds: dict[str, Tensor], batch) -> dict[str, Tensor]:
        return self.head.loss(preds, batch)

    @torch.no_grad()
    def proposals(self, preds: dict[str, Tensor]) -> Proposals:
        """The top-N peaks of the heatmap, decoded to boxes (detached: RoIs carry no gradient)."""
        heat, cls = preds["heatmap"].float().max(dim=1, keepdim=True)
        scores, _, rows, cols = topk_peaks(heat, self.num_proposals, self.peak_kernel)
        classes = torch.gather(cls.flatten(1), 1, rows * heat.shape[-1] + cols)
        codes = preds["box_codes"].detach().float()
        B, n = scores.shape
        batch_idx = torch.arange(B, device=codes.device)[:, None].expand(B, n)
        c = codes.permute(0, 2, 3, 1)[batch_idx, rows, cols]  # (B, n, 10)
        boxes = self.head.coder.decode(c, torch.stack([cols, rows], -1))
        # Sizes must stay positive and finite for IoU and sampling.
        boxes[..., 3:6] = boxes[..., 3:6].clamp(min=0.05, max=50.0)
        boxes = torch.nan_to_num(boxes, nan=0.0, posinf=0.0, neginf=0.0)
        valid = scores > 0
        return Proposals(boxes, scores, classes.long(), valid, torch.zeros_like(valid))


def pad_proposals(props: Proposals, gt_boxes: list[Tensor], gt_labels: list[Tensor]) -> Proposals:
    """Append each sample's GT boxes (training RoIs) after its proposals, padding to the batch max."""
    B, n = props.scores.shape
    m = max((len(g) for g in gt_boxes), default=0)
    if m == 0:
        return props
    dev, dt = props.boxes.device, props.boxes.dtype
    boxes = torch.zeros(B, n + m, 9, device=dev, dtype=dt)
    scores = torch.zeros(B, n + m, device=dev, dtype=props.scores.dtype)
    labels = torch.zeros(B, n + m, device=dev, dtype=torch.long)
    valid = torch.zeros(B, n + m, device=dev, dtype=torch.bool)
    from_gt = torch.zeros(B, n + m, device=dev, dtype=torch.bool)
    boxes[:, :n], scores[:, :n], labels[:, :n], valid[:, :n] = (
        props.boxes,
        props.scores,
        props.labels,
        props.valid,
    )
    for b, (g, lab) in enumerate(zip(gt_boxes, gt_labels)):
        k = len(g)
        if k:
            gb = torch.nan_to_num(g.to(dev, dt), nan=0.0)
            boxes[b, n : n + k] = gb
            scores[b, n : n + k] = 1.0
            labels[b, n : n + k] = lab.to(dev)
            valid[b, n : n + k] = True
            from_gt[b, n : n + k] = True
    return Proposals(boxes, scores, labels, valid, from_gt)


def roi_sample_points(boxes: Tensor) -> Tensor:
    """(..., >=7) boxes -> (..., 5, 2) metric xy of [centre, front, back, left, right] edge midpoints.

    Front/back lie at +-l/2 along the heading (cos yaw, sin yaw); left/right at +-w/2 across it.
    """
    c = boxes[..., 0:2]
    yaw = boxes[..., 6]
    head = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)
    side = torch.stack([-torch.sin(yaw), torch.cos(yaw)], -1)
    hl = (boxes[..., 3:4] / 2) * head
    hw = (boxes[..., 4:5] / 2) * side
    return torch.stack([c, c + hl, c - hl, c + hw, c - hw], -2)


def sample_roi_features(bev: Tensor, boxes: Tensor, grid: BEVGrid) -> Tensor:
    """Bilinear samples of ``bev`` (B, C, H, W) at the 5 RoI points of ``boxes`` (B, N, >=7).

    Returns (B, N, 5 * C): the 5 samples concatenated point-major ([c, front, back, left, right],
    each C values). Points outside the grid sample zeros (``padding_mode="zeros"``).
    """
    B, C = bev.shape[:2]
    N = boxes.shape[1]
    pts = roi_sample_points(boxes.to(bev.dtype))  # (B, N, 5, 2)
    norm = grid.metric_to_normalized(pts).reshape(B, N * 5, 1, 2)
    out = F.grid_sample(
        bev, norm, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # (B, C, N*5, 1)
    return out.squeeze(-1).reshape(B, C, N, 5).permute(0, 2, 3, 1).reshape(B, N, 5 * C)


class RoIEmbedding(nn.Module):
    """MLP from the (5 x C) RoI features to the D-dimensional contrastive space."""

    def __init__(self, in_channels: int, embed_dim: int = 128, hidden: int = 256):
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(in_channels, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, embed_dim),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(x)


def splat_instances(
    values: Tensor,
    boxes: Tensor,
    weights: Tensor,
    grid: BEVGrid,
    sigma_scale: float = 0.5,
    radius_cells: int = 4,
) -> Tensor:
    """Write per-instance vectors into a BEV tensor at each box's footprint (oriented Gaussian).

    Args:
        values: (B, N, C) the vector of each instance.
        boxes: (B, N, >=7) where to write (centre, l, w, yaw).
        weights: (B, N) per-instance weight (0 removes an instance: padding, no match).
        grid: the output BEV grid.
        sigma_scale: the Gaussian's std along/across the heading is ``sigma_scale * l/2`` and
            ``sigma_scale * w/2`` (at least half a cell), so most mass lies inside the box.
        radius_cells: the (2r + 1)^2 window of cells around the centre cell that is written.

    Returns:
        (B, C, H, W): ``sum_i weight_i * g_i(cell) * values_i`` with ``g_i`` peaking at 1 at the
        box centre. Vectorised over instances and window cells (no Python loop over instances).
    """
    B, N, C = values.shape
    H, W = grid.H, grid.W
    dtype = values.dtype
    # Accumulate in float32 (also under bf16 autocast: scatter_add needs one dtype, and sums of
    # many bf16 terms lose precision).
    acc = torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype
    values, boxes, weights = values.to(acc), boxes.to(acc), weights.to(acc)
    out = values.new_zeros(B, C, H * W)
    if N == 0:
        return out.view(B, C, H, W).to(dtype)
    r = int(radius_cells)
    offs = torch.arange(-r, r + 1, device=values.device)
    dy, dx = torch.meshgrid(offs, offs, indexing="ij")
    dx, dy = dx.reshape(-1), dy.reshape(-1)  # (S,)
    cx = (boxes[..., 0] - grid.xbound[0]) / grid.dx  # continuous col
    cy = (boxes[..., 1] - grid.ybound[0]) / grid.dy
    col = torch.floor(cx).long()[..., None] + dx  # (B, N, S)
    row = torch.floor(cy).long()[..., None] + dy
    # Metric offset of each window cell's centre from the box centre.
    px = (col.to(values.dtype) + 0.5) * grid.dx + grid.xbound[0] - boxes[..., 0:1]
    py = (row.to(values.dtype) + 0.5) * grid.dy + grid.ybound[0] - boxes[..., 1:2]
    c, s = torch.cos(boxes[..., 6:7]), torch.sin(boxes[..., 6:7])
    along = c * px + s * py
    across = -s * px + c * py
    half_cell = 0.5 * min(grid.dx, grid.dy)
    sl = (sigma_scale * boxes[..., 3:4] / 2).clamp(min=half_cell)
    sw = (sigma_scale * boxes[..., 4:5] / 2).clamp(min=half_cell)
    g = torch.exp(-0.5 * ((along / sl) ** 2 + (across / sw) ** 2))  # (B, N, S)
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    g = g * inside * weights[..., None]
    flat = (row.clamp(0, H - 1) * W + col.clamp(0, W - 1)).reshape(B, -1)  # (B, N*S)
    contrib = (g[..., None] * values[:, :, None, :]).reshape(B, -1, C)  # (B, N*S, C)
    out.scatter_add_(2, flat[:, None, :].expand(B, C, flat.shape[1]), contrib.transpose(1, 2))
    return out.view(B, C, H, W).to(dtype)
