"""CenterPoint-style dense head, and max-pool peak extraction (no NMS).

``CenterPointHead``: an optional BEV decoder, a shared 3x3 conv, a dense per-class heatmap and a
dense regression of the box code (``heads/coder.py``) at every cell. Training: Gaussian focal
loss on the heatmap and L1 on the codes at the cells that contain a GT centre. Decoding: the
top-K local maxima of the heatmap (``topk_peaks``), each decoded with the code at its cell.

Deviation from CenterPoint: all classes share one heatmap head and one regression head (one
"task"); CenterPoint splits the 10 classes into 6 task groups with a head each.

The peak extraction and the other shared pieces are in ``heads/common.py``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from contrastalign.config.choices import RadiusRule
from contrastalign.data.collate import Batch
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.bev_decoder import build_bev_decoder
from contrastalign.models.heads.coder import CODE_SIZE, BoxCoder
from contrastalign.models.heads.common import (
    HEATMAP_INIT_BIAS,
    check_bev_size,
    check_decoder_fits,
    conv_bn_relu,
    select_detections,
    topk_peaks,
)
from contrastalign.models.heads.targets import batch_heatmap_targets
from contrastalign.models.losses import gaussian_focal_loss, weighted_l1_loss
from contrastalign.models.types import Detections

__all__ = ["CenterPointHead", "topk_peaks"]


class CenterPointHead(nn.Module):
    """Dense heatmap + box-code regression head; ``forward(bev (B, in_channels, H, W)) -> preds``.

    preds:
        ``heatmap`` (B, num_classes, H, W) sigmoid scores (detached, for decoding and viz);
        ``heatmap_logits`` (B, num_classes, H, W);
        ``box_codes`` (B, 10, H, W), the code of the box centred near each cell, relative to it.

    Args:
        in_channels: channels of the input BEV (given by the detector).
        xbound, ybound: the BEV grid of the head's output (``grid.xbound``/``grid.ybound``).
        num_classes: heatmap channels (10 nuScenes classes).
        decoder: ``BEVDecoder`` keyword arguments, or None to work on the input BEV directly.
        shared_channels, head_channels: widths of the shared conv and of each branch's hidden conv.
        peak_kernel: max-pool size(s) for ``topk_peaks`` at decoding.
        num_peaks: peaks decoded per sample (CenterPoint: 500).
        score_threshold, max_boxes: ``Detections`` filter.
        gaussian_overlap, min_radius, radius_rule: heatmap targets (``heads/targets.py``).
        code_weights: L1 weights of the 10 codes (velocity 0.2 as CenterPoint/TransFusion).
        heatmap_alpha, heatmap_gamma: Gaussian focal loss exponents (2, 4).
        loss_heatmap_weight, loss_bbox_weight: loss weights (CenterPoint: 1, 0.25).
    """

    def __init__(
        self,
        in_channels: int,
        xbound: Sequence[float],
        ybound: Sequence[float],
        num_classes: int = 10,
        decoder: Mapping | None = None,
        shared_channels: int = 64,
        head_channels: int = 64,
        peak_kernel: int | Sequence[int] = 3,
        num_peaks: int = 500,
        score_threshold: float = 0.1,
        max_boxes: int = 500,
        gaussian_overlap: float = 0.1,
        min_radius: int = 2,
        radius_rule: RadiusRule = RadiusRule.centerpoint,
        code_weights: Sequence[float] = (1.0,) * 8 + (0.2, 0.2),
        heatmap_alpha: float = 2.0,
        heatmap_gamma: float = 4.0,
        loss_heatmap_weight: float = 1.0,
        loss_bbox_weight: float = 0.25,
    ):
        super().__init__()
        self.grid = BEVGrid.from_bounds(xbound, ybound)
        self.coder = BoxCoder(self.grid)
        self.num_classes = int(num_classes)
        self.decoder = build_bev_decoder(in_channels, decoder)
        check_decoder_fits(self.decoder, self.grid, "CenterPointHead")
        cin = self.decoder.out_channels if self.decoder is not None else int(in_channels)
        self.shared = conv_bn_relu(cin, shared_channels)
        self.heatmap_branch = nn.Sequential(
            conv_bn_relu(shared_channels, head_channels),
            nn.Conv2d(head_channels, self.num_classes, 3, padding=1),
        )
        self.box_branch = nn.Sequential(
            conv_bn_relu(shared_channels, head_channels), nn.Conv2d(head_channels, CODE_SIZE, 3, padding=1)
        )
        nn.init.constant_(self.heatmap_branch[-1].bias, HEATMAP_INIT_BIAS)
        self.peak_kernel = peak_kernel if isinstance(peak_kernel, int) else [int(v) for v in peak_kernel]
        self.num_peaks = int(num_peaks)
        self.score_threshold = float(score_threshold)
        self.max_boxes = int(max_boxes)
        self.target_args = {
            "overlap": float(gaussian_overlap),
            "min_radius": int(min_radius),
            "rule": radius_rule,
        }
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f"head.code_weights needs {CODE_SIZE} values, got {len(code_weights)}")
        self.code_weights = [float(v) for v in code_weights]
        self.heatmap_alpha, self.heatmap_gamma = float(heatmap_alpha), float(heatmap_gamma)
        self.loss_heatmap_weight, self.loss_bbox_weight = float(loss_heatmap_weight), float(loss_bbox_weight)

    def forward(self, bev: Tensor) -> dict[str, Tensor]:
        x = self.decoder(bev) if self.decoder is not None else bev
        check_bev_size(x, self.grid, "CenterPointHead")
        x = self.shared(x)
        logits = self.heatmap_branch(x)
        return {
            "heatmap": logits.detach().sigmoid(),
            "heatmap_logits": logits,
            "box_codes": self.box_branch(x),
        }

    def targets(self, batch: Batch, device: torch.device) -> tuple[Tensor, list]:
        """``batch_heatmap_targets`` on this head's grid: ((B, num_classes, H, W), per-sample targets)."""
        return batch_heatmap_targets(
            batch.gt_boxes, batch.gt_labels, self.grid, self.num_classes, device, **self.target_args
        )

    def loss(self, preds: dict[str, Tensor], batch: Batch, targets: tuple | None = None) -> dict[str, Tensor]:
        """``loss_heatmap`` (Gaussian focal / peaks) and ``loss_bbox`` (L1 at GT cells / GT count), weighted.

        ``targets``: this batch's ``self.targets(batch, device)``, when a caller already has them
        (two heads on one grid share them).
        """
        # Losses in float32 even under autocast: focal terms underflow in half precision.
        logits, codes = preds["heatmap_logits"].float(), preds["box_codes"].float()
        target_heatmap, per_sample = targets if targets is not None else self.targets(batch, logits.device)
        pred_rows, target_rows = [], []
        for b, t in enumerate(per_sample):
            cols, rows = t.cells[:, 0], t.cells[:, 1]
            pred_rows.append(codes[b][:, rows, cols].T)
            gt = batch.gt_boxes[b].to(codes.device, codes.dtype)[t.keep]
            target_rows.append(self.coder.encode(gt, t.cells))
        pred, target = torch.cat(pred_rows), torch.cat(target_rows)
        num_boxes = max(pred.shape[0], 1)
        num_peaks = max(float(target_heatmap.eq(1).sum()), 1.0)
        heat = gaussian_focal_loss(logits, target_heatmap, self.heatmap_alpha, self.heatmap_gamma) / num_peaks
        bbox = weighted_l1_loss(pred, target, self.code_weights) / num_boxes
        return {"loss_heatmap": self.loss_heatmap_weight * heat, "loss_bbox": self.loss_bbox_weight * bbox}

    @torch.no_grad()
    def decode(self, preds: dict[str, Tensor]) -> list[Detections]:
        """Peaks of the heatmap -> one ``Detections`` per sample (LiDAR frame, (M, 9) boxes)."""
        scores, classes, rows, cols = topk_peaks(preds["heatmap"].float(), self.num_peaks, self.peak_kernel)
        codes = preds["box_codes"].float()
        out = []
        for b in range(codes.shape[0]):
            c = codes[b][:, rows[b], cols[b]].T  # (k, 10)
            boxes = self.coder.decode(c, torch.stack([cols[b], rows[b]], -1))
            out.append(select_detections(boxes, scores[b], classes[b], self.score_threshold, self.max_boxes))
        return out
