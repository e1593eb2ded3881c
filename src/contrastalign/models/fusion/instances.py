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
- ``conv_splat_instances``: ``conv2d(splat_instances(...), weight)`` computed on the footprints
  only. The instance channels of the fuser's input are zero outside the few footprints, so the
  fusions convolve them this way instead of densely (``docs/benchmarks.md``).
- ``avg_pool_bev``: ``F.avg_pool2d(x, s)`` by strided adds (the proposal heads' input; the NCHW
  CPU kernel of ``avg_pool2d`` is about 10x slower at these sizes).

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
from contrastalign.models.heads.centerpoint import CenterPointHead
from contrastalign.models.heads.common import topk_peaks

__all__ = [
    "Proposals",
    "ProposalHead",
    "roi_sample_points",
    "sample_roi_features",
    "RoIEmbedding",
    "splat_instances",
    "conv_splat_instances",
    "avg_pool_bev",
    "pad_proposals",
    "object_counterparts",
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
            bev = avg_pool_bev(bev, self.stride)
        return self.head(bev)

    def loss(self, preds: dict[str, Tensor], batch, targets: tuple | None = None) -> dict[str, Tensor]:
        return self.head.loss(preds, batch, targets)

    def same_targets(self, other: ProposalHead) -> bool:
        """Whether ``other`` draws the same heatmap targets (same grid, classes and radius rule)."""
        a, b = self.head, other.head
        return (a.grid, a.num_classes, a.target_args) == (b.grid, b.num_classes, b.target_args)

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


def object_counterparts(boxes: Tensor, valid: Tensor, batch, radius: float) -> tuple[Tensor, Tensor]:
    """For each box, the camera counterpart of the GT object it lies on: the GT box whose BEV
    centre is nearest, if within ``radius`` metres (``Batch.counterparts``: where the camera
    branch put that object).

    Args: boxes (B, N, >=2), valid (B, N) bool; ``batch.gt_boxes`` and ``batch.counterparts(b)``.
    Returns: (xy (B, N, 2), NaN where none; ok (B, N) bool: valid, on an object, counterpart known).
    """
    B, N = valid.shape
    xy = boxes.new_full((B, N, 2), float("nan"))
    ok = torch.zeros_like(valid)
    for b in range(B):
        gt = batch.gt_boxes[b].to(boxes.device, boxes.dtype)
        if len(gt) == 0 or N == 0:
            continue
        cp = batch.counterparts(b).to(boxes.device, boxes.dtype)
        dist, g = torch.cdist(boxes[b, :, :2].float(), gt[:, :2].float()).min(1)
        ok[b] = valid[b] & (dist <= radius) & torch.isfinite(cp[g, :2]).all(1)
        xy[b] = torch.where(ok[b, :, None], cp[g, :2], xy[b])
    return xy, ok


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


def avg_pool_bev(x: Tensor, stride: int) -> Tensor:
    """``F.avg_pool2d(x, stride)`` (kernel = stride, no padding, trailing rows/columns that do not
    fill a window dropped) for (B, C, H, W) -> (B, C, H // stride, W // stride).

    Rows are summed first (contiguous runs of W values), then columns, by strided adds: on CPU
    this is about 10x faster than ``avg_pool2d``'s NCHW kernel on BEV-sized maps, forward and
    backward (``benchmarks/contrastalign_overhead.py`` times both).
    """
    s = int(stride)
    if s == 1:
        return x
    B, C, H, W = x.shape
    h, w = H // s, W // s
    if h == 0 or w == 0:
        raise ValueError(f"avg_pool_bev: a {H} x {W} map is smaller than the pooling stride {s}")
    rows = x[:, :, : h * s, : w * s].reshape(B, C, h, s, w * s)
    acc = rows[:, :, :, 0]
    for i in range(1, s):
        acc = acc + rows[:, :, :, i]
    cols = acc.reshape(B, C, h, w, s)
    out = cols[..., 0]
    for j in range(1, s):
        out = out + cols[..., j]
    return out * (1.0 / (s * s))


def _footprints(
    boxes: Tensor, weights: Tensor, grid: BEVGrid, sigma_scale: float, radius_cells: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The oriented-Gaussian footprint of every box on its (2r + 1)^2 window of cells.

    Args: boxes (B, N, >=7), weights (B, N), both of the dtype to compute in.
    Returns: ``(row0, col0, offsets, g)``: the centre cell (B, N) int64 of each box, the window's
        (S, 2) [dy, dx] offsets (S = (2r + 1)^2, row-major), and g (B, N, S), the Gaussian times
        the box's weight, 0 at window cells outside the grid.
    """
    H, W = grid.H, grid.W
    r = int(radius_cells)
    offs = torch.arange(-r, r + 1, device=boxes.device)
    dy, dx = torch.meshgrid(offs, offs, indexing="ij")
    dx, dy = dx.reshape(-1), dy.reshape(-1)  # (S,)
    col0 = torch.floor((boxes[..., 0] - grid.xbound[0]) / grid.dx).long()  # (B, N)
    row0 = torch.floor((boxes[..., 1] - grid.ybound[0]) / grid.dy).long()
    col = col0[..., None] + dx  # (B, N, S)
    row = row0[..., None] + dy
    # Metric offset of each window cell's centre from the box centre.
    px = (col.to(boxes.dtype) + 0.5) * grid.dx + grid.xbound[0] - boxes[..., 0:1]
    py = (row.to(boxes.dtype) + 0.5) * grid.dy + grid.ybound[0] - boxes[..., 1:2]
    c, s = torch.cos(boxes[..., 6:7]), torch.sin(boxes[..., 6:7])
    along = c * px + s * py
    across = -s * px + c * py
    half_cell = 0.5 * min(grid.dx, grid.dy)
    sl = (sigma_scale * boxes[..., 3:4] / 2).clamp(min=half_cell)
    sw = (sigma_scale * boxes[..., 4:5] / 2).clamp(min=half_cell)
    g = torch.exp(-0.5 * ((along / sl) ** 2 + (across / sw) ** 2))  # (B, N, S)
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    return row0, col0, torch.stack([dy, dx], 1), g * inside * weights[..., None]


def _acc_dtype(*tensors: Tensor) -> torch.dtype:
    # Accumulate in float32 (also under bf16 autocast: scatter_add needs one dtype, and sums of
    # many bf16 terms lose precision).
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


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
    acc = _acc_dtype(values)
    values, boxes, weights = values.to(acc), boxes.to(acc), weights.to(acc)
    out = values.new_zeros(B, C, H * W)
    if N == 0:
        return out.view(B, C, H, W).to(dtype)
    row0, col0, offs, g = _footprints(boxes, weights, grid, sigma_scale, radius_cells)
    row = (row0[..., None] + offs[:, 0]).clamp(0, H - 1)
    col = (col0[..., None] + offs[:, 1]).clamp(0, W - 1)
    flat = (row * W + col).reshape(B, -1)  # (B, N*S); cells outside the grid carry g = 0
    contrib = (g[..., None] * values[:, :, None, :]).reshape(B, -1, C)  # (B, N*S, C)
    out.scatter_add_(2, flat[:, None, :].expand(B, C, flat.shape[1]), contrib.transpose(1, 2))
    return out.view(B, C, H, W).to(dtype)


def conv_splat_instances(
    values: Tensor,
    boxes: Tensor,
    weights: Tensor,
    grid: BEVGrid,
    weight: Tensor,
    sigma_scale: float = 0.5,
    radius_cells: int = 4,
) -> Tensor:
    """``F.conv2d(splat_instances(values, boxes, weights, grid, ...), weight, padding=k // 2)``
    without the dense (B, C, H, W) map.

    The splat is linear in the values, so each instance's share of the convolution is its
    (2r + 1)^2 Gaussian window convolved with its own 3 x 3 (k_h x k_w) kernel
    ``U_i[o, k] = sum_c weight[o, c, k] values_i[c]``: a (2r + 1 + 2 p)^2 patch, p = k // 2,
    scattered into the grid. Cost: N (C + (2r + 1 + 2p)^2) O k_h k_w multiply-adds instead of
    H W C O k_h k_w (at the demo preset, 50 instances: 4.5 M instead of 311 M).

    Args:
        values (B, N, C), boxes (B, N, >=7), weights (B, N), grid, sigma_scale, radius_cells:
            as ``splat_instances``.
        weight: (O, C, k_h, k_w) a stride-1, unbiased convolution's kernel, odd k_h and k_w
            ("same" zero padding).

    Returns:
        (B, O, H, W), in float32 for half-precision inputs (and under autocast), else in the
        promoted dtype of ``values`` and ``weight``.
    """
    B, N, C = values.shape
    if weight.ndim != 4 or weight.shape[1] != C or weight.shape[2] % 2 == 0 or weight.shape[3] % 2 == 0:
        raise ValueError(
            f"conv_splat_instances: weight must be (O, {C}, k_h, k_w) with odd k_h, k_w for {C}-channel "
            f"values, got {tuple(weight.shape)}"
        )
    O, _, kh, kw = weight.shape
    ph, pw = kh // 2, kw // 2
    H, W = grid.H, grid.W
    acc = _acc_dtype(values, weight)
    with torch.autocast(device_type=values.device.type, enabled=False):
        values, boxes, weights, weight = values.to(acc), boxes.to(acc), weights.to(acc), weight.to(acc)
        out = values.new_zeros(B, O, H * W)
        if N == 0:
            return out.view(B, O, H, W) + weight.sum() * 0.0
        r = int(radius_cells)
        n = 2 * r + 1
        row0, col0, _, g = _footprints(boxes, weights, grid, sigma_scale, r)
        # patches[i, k, l]: the window's Gaussian at the input cell that kernel tap k reads for
        # output cell l of the extended (n + 2 ph) x (n + 2 pw) window (zero beyond the window).
        windows = F.pad(g.reshape(B * N, 1, n, n), (2 * pw, 2 * pw, 2 * ph, 2 * ph))
        patches = F.unfold(windows, (kh, kw))  # (B N, kh kw, L)
        ey = torch.arange(-(r + ph), r + ph + 1, device=values.device)
        ex = torch.arange(-(r + pw), r + pw + 1, device=values.device)
        row = row0[..., None, None] + ey[:, None]  # (B, N, n + 2 ph, 1)
        col = col0[..., None, None] + ex[None, :]  # (B, N, 1, n + 2 pw)
        # Output cells outside the grid do not exist (masked on the small patches, not on the
        # O-channel contributions).
        inside = (row >= 0) & (row < H) & (col >= 0) & (col < W)
        patches = patches * inside.reshape(B * N, 1, -1)
        kernels = (values.reshape(B * N, C) @ weight.permute(1, 0, 2, 3).reshape(C, -1)).view(
            B * N, O, kh * kw
        )
        contrib = torch.bmm(kernels, patches)  # (B N, O, L)
        contrib = contrib.view(B, N, O, -1).permute(0, 2, 1, 3).reshape(B, O, -1)  # (B, O, N L)
        flat = (row.clamp(0, H - 1) * W + col.clamp(0, W - 1)).reshape(B, 1, -1)  # (B, 1, N L)
        out.scatter_add_(2, flat.expand(B, O, flat.shape[2]), contrib)
        return out.view(B, O, H, W)
