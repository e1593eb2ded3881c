"""TransFusion(-L) head as BEVFusion uses it (ANCHORS.md "TransFusion head").

Pipeline on a BEV map (B, C, H, W), rows = y, columns = x:
1. optional BEV decoder (SECOND + SECONDFPN), then a shared 3x3 conv -> (B, hidden, H, W);
2. a dense class heatmap (conv-BN-ReLU, conv), trained with a Gaussian focal loss;
3. query init: the ``num_proposals`` highest local maxima of the sigmoid heatmap (3x3 max-pool;
   1x1, i.e. no suppression, for pedestrian and traffic_cone), each query taking the shared
   feature at its cell plus a 1x1-conv encoding of its class one-hot;
4. one transformer decoder layer: self-attention among queries, cross-attention to the
   flattened BEV, FFN; learned positional embeddings of the (normalised) cell centres;
5. per-query FFNs: centre offset (2, cells from the query's cell centre), height (1), log
   dimensions (3), sin/cos yaw (2), velocity (2), class logits (num_classes).
Score of a query = sigmoid(its logit for its init class) x its heatmap score. No NMS.

Training: Hungarian assignment (``heads/assign.py``) of queries to GT boxes; sigmoid focal loss
on classes and L1 on box codes, both divided by the number of matched queries (at least 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.classes import CLASS_TO_ID
from contrastalign.config.choices import RadiusRule
from contrastalign.data.collate import Batch
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.assign import assign
from contrastalign.models.heads.bev_decoder import build_bev_decoder
from contrastalign.models.heads.coder import CODE_SIZE, BoxCoder
from contrastalign.models.heads.common import (
    HEATMAP_INIT_BIAS,
    check_bev_size,
    check_decoder_fits,
    select_detections,
    topk_peaks,
)
from contrastalign.models.heads.targets import batch_heatmap_targets
from contrastalign.models.losses import gaussian_focal_loss, sigmoid_focal_loss, weighted_l1_loss
from contrastalign.models.types import Detections

__all__ = ["TransFusionHead", "TransFusionDecoderLayer", "PositionEmbedding"]

# Box-code groups predicted by separate FFNs, in the coder's order (heads/coder.py).
_BOX_OUTPUTS = (("center", 2), ("height", 1), ("dim", 3), ("rot", 2), ("vel", 2))
# Log-dimensions are clamped before exp() when decoding for the matching cost, so that an
# untrained query cannot produce an infinite box (e^5 = 148 m is far beyond any object).
_LOG_DIM_RANGE = (-10.0, 5.0)


class PositionEmbedding(nn.Module):
    """Learned embedding of 2-D positions: (B, N, 2) in [0, 1] -> (B, N, channels)."""

    def __init__(self, channels: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(2, channels, 1),
            nn.BatchNorm1d(channels),
            nn.ReLU(inplace=True),
            nn.Conv1d(channels, channels, 1),
        )

    def forward(self, pos: Tensor) -> Tensor:
        return self.net(pos.transpose(1, 2)).transpose(1, 2)


class TransFusionDecoderLayer(nn.Module):
    """Post-norm decoder layer: self-attention, cross-attention, FFN (TransFusion's layout).

    Positional embeddings are added to the queries before both attentions and to the keys and
    values of the cross-attention, as TransFusion does.
    """

    def __init__(self, channels: int, num_heads: int, ffn_channels: int, dropout: float):
        super().__init__()
        if channels % num_heads:
            raise ValueError(f"hidden_channels ({channels}) must be divisible by num_heads ({num_heads})")
        self.self_attn = nn.MultiheadAttention(channels, num_heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(channels, num_heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(
            nn.Linear(channels, ffn_channels),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(ffn_channels, channels),
        )
        self.norms = nn.ModuleList([nn.LayerNorm(channels) for _ in range(3)])
        self.drops = nn.ModuleList([nn.Dropout(dropout) for _ in range(3)])
        self.query_pos = PositionEmbedding(channels)
        self.key_pos = PositionEmbedding(channels)

    def forward(self, query: Tensor, key: Tensor, query_pos: Tensor, key_pos: Tensor) -> Tensor:
        """query (B, N, C), key (B, HW, C), positions (B, N, 2) / (B, HW, 2) -> (B, N, C)."""
        qp, kp = self.query_pos(query_pos), self.key_pos(key_pos)
        q = query + qp
        query = self.norms[0](query + self.drops[0](self.self_attn(q, q, q, need_weights=False)[0]))
        k = key + kp
        attended = self.cross_attn(query + qp, k, k, need_weights=False)[0]
        query = self.norms[1](query + self.drops[1](attended))
        return self.norms[2](query + self.drops[2](self.ffn(query)))


def _ffn(cin: int, hidden: int, cout: int, bias_init: float | None = None) -> nn.Sequential:
    out = nn.Conv1d(hidden, cout, 1)
    if bias_init is not None:
        nn.init.constant_(out.bias, bias_init)
    return nn.Sequential(
        nn.Conv1d(cin, hidden, 1, bias=False), nn.BatchNorm1d(hidden), nn.ReLU(inplace=True), out
    )


class TransFusionHead(nn.Module):
    """``forward(bev (B, in_channels, H, W)) -> preds``; ``loss(preds, batch)``; ``decode(preds)``.

    preds (N = num_proposals, K = num_classes):
        ``heatmap`` (B, K, H, W) sigmoid of the dense heatmap (detached; viz and query init);
        ``heatmap_logits`` (B, K, H, W);
        ``query_cells`` (B, N, 2) int64 (col, row) of each query's cell;
        ``query_labels`` (B, N) int64 class the query was initialised from;
        ``query_scores`` (B, N) its heatmap score;
        ``cls_logits`` (B, N, K);
        ``box_codes`` (B, N, 10) relative to the query's cell (``heads/coder.py``).

    Args:
        in_channels: fused BEV channels (given by the detector).
        xbound, ybound: the head's BEV grid (``grid.xbound``/``grid.ybound``).
        num_classes: 10 nuScenes classes.
        decoder: ``BEVDecoder`` keyword arguments (BEVFusion: SECOND [128, 256] x [5, 5] layers,
            strides [1, 2]; FPN [256, 256], upsample [1, 2]), or None.
        hidden_channels: query / shared-conv width (TransFusion: 128).
        num_proposals: queries per sample (TransFusion nuScenes: 200).
        num_heads, ffn_channels, dropout: decoder layer (8, 256, 0.1).
        head_channels: hidden width of the prediction FFNs (64).
        peak_kernel: max-pool size for query init (3); ``unsuppressed_classes`` use 1.
        cls_cost_weight, reg_cost_weight, iou_cost_weight: matching cost (0.15, 0.25, 0.25).
        focal_alpha, focal_gamma: class focal loss (0.25, 2).
        heatmap_alpha, heatmap_gamma: Gaussian focal loss (2, 4).
        gaussian_overlap, min_radius, radius_rule: heatmap targets (0.1, 2, "centerpoint").
        code_weights: L1 weights ([1] * 8 + [0.2, 0.2]).
        loss_heatmap_weight, loss_cls_weight, loss_bbox_weight: (1, 1, 0.25).
        score_threshold, max_boxes: ``Detections`` filter (BEVFusion: 0, all 200 queries).
    """

    def __init__(
        self,
        in_channels: int,
        xbound: Sequence[float],
        ybound: Sequence[float],
        num_classes: int = 10,
        decoder: Mapping | None = None,
        hidden_channels: int = 128,
        num_proposals: int = 200,
        num_heads: int = 8,
        ffn_channels: int = 256,
        dropout: float = 0.1,
        head_channels: int = 64,
        peak_kernel: int = 3,
        unsuppressed_classes: Sequence[str] = ("pedestrian", "traffic_cone"),
        cls_cost_weight: float = 0.15,
        reg_cost_weight: float = 0.25,
        iou_cost_weight: float = 0.25,
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        heatmap_alpha: float = 2.0,
        heatmap_gamma: float = 4.0,
        gaussian_overlap: float = 0.1,
        min_radius: int = 2,
        radius_rule: RadiusRule = RadiusRule.centerpoint,
        code_weights: Sequence[float] = (1.0,) * 8 + (0.2, 0.2),
        loss_heatmap_weight: float = 1.0,
        loss_cls_weight: float = 1.0,
        loss_bbox_weight: float = 0.25,
        score_threshold: float = 0.0,
        max_boxes: int = 200,
    ):
        super().__init__()
        self.grid = BEVGrid.from_bounds(xbound, ybound)
        self.coder = BoxCoder(self.grid)
        self.num_classes = K = int(num_classes)
        if int(num_proposals) < 1:
            # Zero queries would reach the decoder's 1x1 convs as an empty sequence and fail
            # with a kernel-size error in the first forward.
            raise ValueError(
                f"head.num_proposals must be >= 1 (TransFusion: 200 queries), got {num_proposals}"
            )
        self.num_proposals = int(num_proposals)
        self.decoder = build_bev_decoder(in_channels, decoder)
        check_decoder_fits(self.decoder, self.grid, "TransFusionHead")
        cin = self.decoder.out_channels if self.decoder is not None else int(in_channels)
        self.shared_conv = nn.Conv2d(cin, hidden_channels, 3, padding=1)
        self.heatmap_head = nn.Sequential(
            nn.Conv2d(hidden_channels, hidden_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(hidden_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden_channels, K, 3, padding=1),
        )
        nn.init.constant_(self.heatmap_head[-1].bias, HEATMAP_INIT_BIAS)
        self.class_encoding = nn.Conv1d(K, hidden_channels, 1)
        self.decoder_layer = TransFusionDecoderLayer(hidden_channels, num_heads, ffn_channels, dropout)
        for p in self.decoder_layer.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        self.box_ffns = nn.ModuleDict(
            {name: _ffn(hidden_channels, head_channels, n) for name, n in _BOX_OUTPUTS}
        )
        self.cls_ffn = _ffn(hidden_channels, head_channels, K, HEATMAP_INIT_BIAS)

        self.peak_kernels = [int(peak_kernel)] * K
        for name in unsuppressed_classes:
            cid = CLASS_TO_ID.get(str(name))
            if cid is None or cid >= K:
                raise ValueError(
                    f"head.unsuppressed_classes has {name!r}, which is not one of the first {K} classes "
                    f"{list(CLASS_TO_ID)[:K]}"
                )
            self.peak_kernels[cid] = 1
        self.cost_weights = {
            "cls_weight": cls_cost_weight,
            "reg_weight": reg_cost_weight,
            "iou_weight": iou_cost_weight,
        }
        self.focal = (float(focal_alpha), float(focal_gamma))
        self.heatmap_focal = (float(heatmap_alpha), float(heatmap_gamma))
        self.target_args = {
            "overlap": float(gaussian_overlap),
            "min_radius": int(min_radius),
            "rule": radius_rule,
        }
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f"head.code_weights needs {CODE_SIZE} values, got {len(code_weights)}")
        self.code_weights = [float(v) for v in code_weights]
        self.loss_weights = {
            "loss_heatmap": float(loss_heatmap_weight),
            "loss_cls": float(loss_cls_weight),
            "loss_bbox": float(loss_bbox_weight),
        }
        self.score_threshold = float(score_threshold)
        self.max_boxes = int(max_boxes)

    def _normalised_centres(self, cols: Tensor, rows: Tensor) -> Tensor:
        return torch.stack([(cols.float() + 0.5) / self.grid.W, (rows.float() + 0.5) / self.grid.H], -1)

    def forward(self, bev: Tensor) -> dict[str, Tensor]:
        x = self.decoder(bev) if self.decoder is not None else bev
        check_bev_size(x, self.grid, "TransFusionHead")
        feat = self.shared_conv(x)  # (B, C, H, W)
        B, C, H, W = feat.shape
        logits = self.heatmap_head(feat)
        heatmap = logits.detach().sigmoid()
        scores, labels, rows, cols = topk_peaks(heatmap, self.num_proposals, self.peak_kernels)
        flat = feat.flatten(2)  # (B, C, HW)
        index = (rows * W + cols)[:, None].expand(-1, C, -1)
        query = flat.gather(2, index) + self.class_encoding(
            F.one_hot(labels, self.num_classes).transpose(1, 2).to(feat.dtype)
        )
        # Key i is flattened cell (i // W, i % W), as in ``feat.flatten(2)``.
        all_rows = torch.arange(H, device=feat.device).repeat_interleave(W)
        all_cols = torch.arange(W, device=feat.device).repeat(H)
        key_pos = self._normalised_centres(all_cols, all_rows)[None].expand(B, -1, -1)
        query_pos = self._normalised_centres(cols, rows)
        q = self.decoder_layer(query.transpose(1, 2), flat.transpose(1, 2), query_pos, key_pos).transpose(
            1, 2
        )
        box_codes = torch.cat([self.box_ffns[name](q) for name, _ in _BOX_OUTPUTS], 1).transpose(1, 2)
        return {
            "heatmap": heatmap,
            "heatmap_logits": logits,
            "query_cells": torch.stack([cols, rows], -1),
            "query_labels": labels,
            "query_scores": scores,
            "cls_logits": self.cls_ffn(q).transpose(1, 2),
            "box_codes": box_codes,
        }

    def _boxes_for_matching(self, codes: Tensor, cells: Tensor) -> Tensor:
        c = codes.detach().float().clone()
        c[..., 3:6] = c[..., 3:6].clamp(*_LOG_DIM_RANGE)
        return self.coder.decode(c, cells)

    def loss(self, preds: dict[str, Tensor], batch: Batch) -> dict[str, Tensor]:
        """``loss_heatmap``, ``loss_cls``, ``loss_bbox`` (already weighted); GT outside the grid is ignored."""
        # Losses in float32 even under autocast: focal terms underflow in half precision.
        logits, cls_logits, codes = (preds[k].float() for k in ("heatmap_logits", "cls_logits", "box_codes"))
        cells = preds["query_cells"]
        target_heatmap, per_sample = batch_heatmap_targets(
            batch.gt_boxes, batch.gt_labels, self.grid, self.num_classes, logits.device, **self.target_args
        )
        cls_target = torch.zeros_like(cls_logits)
        box_target = torch.zeros_like(codes)
        box_weight = codes.new_zeros(codes.shape[:2])
        for b, t in enumerate(per_sample):
            gt = batch.gt_boxes[b].to(codes.device, torch.float32)[t.keep]
            labels = batch.gt_labels[b].to(codes.device)[t.keep]
            pred_boxes = self._boxes_for_matching(codes[b], cells[b])
            match = assign(cls_logits[b].detach(), pred_boxes, gt, labels, self.grid, **self.cost_weights)
            cls_target[b, match.pred_idx, labels[match.gt_idx]] = 1
            box_target[b, match.pred_idx] = self.coder.encode(gt[match.gt_idx], cells[b, match.pred_idx]).to(
                codes.dtype
            )
            box_weight[b, match.pred_idx] = 1
        num_pos = max(float(box_weight.sum()), 1.0)
        num_peaks = max(float(target_heatmap.eq(1).sum()), 1.0)
        losses = {
            "loss_heatmap": gaussian_focal_loss(logits, target_heatmap, *self.heatmap_focal) / num_peaks,
            "loss_cls": sigmoid_focal_loss(cls_logits, cls_target, *self.focal) / num_pos,
            "loss_bbox": weighted_l1_loss(codes, box_target, self.code_weights, box_weight) / num_pos,
        }
        return {k: self.loss_weights[k] * v for k, v in losses.items()}

    @torch.no_grad()
    def decode(self, preds: dict[str, Tensor]) -> list[Detections]:
        """Queries -> one ``Detections`` per sample, LiDAR frame (M, 9) boxes, no NMS."""
        labels = preds["query_labels"]
        cls_prob = preds["cls_logits"].float().sigmoid().gather(-1, labels[..., None]).squeeze(-1)
        scores = cls_prob * preds["query_scores"].float()
        boxes = self.coder.decode(preds["box_codes"].float(), preds["query_cells"])
        return [
            select_detections(boxes[b], scores[b], labels[b], self.score_threshold, self.max_boxes)
            for b in range(boxes.shape[0])
        ]
