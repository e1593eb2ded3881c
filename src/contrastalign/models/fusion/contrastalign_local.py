"""``fusion=contrastalign_local``: instance alignment trained on the task it performs.

ContrastAlign's parts (L-Instance and C-Instance proposal heads, 5-point RoI features, RoI
embeddings, InfoNCE, the splat into the fuser's input), recomposed so that what the loss teaches
is what the retrieval does (``docs/methods.md``, "ContrastAlign-local"):

1. **Candidates that contain the displaced counterpart.** For each LiDAR instance (a predicted
   L-Instance proposal scoring at least ``score_threshold``), the candidates are camera-BEV RoI
   features sampled at its own box translated by every offset of a square grid of pitch
   ``offset_step`` within ``search_radius`` metres, the zero offset included, plus a learned
   *null* candidate, so that an instance whose camera counterpart is out of reach or
   absent can abstain (``null_candidate``).
2. **Trained on that task.** InfoNCE over exactly that candidate set. The positive is defined by
   identity: the candidate nearest to where the camera branch put the object (``Batch.
   counterparts``: the object's centre mapped through the camera that sees it with the true and
   the told calibration, or where it stood at a lagged camera's capture time), as a Gaussian
   soft label of std ``label_sigma`` over the candidates. A LiDAR instance on no object, or whose
   counterpart lies beyond the grid, has the null candidate as its positive. The undisplaced
   location (offset 0) is a candidate like any other, so under misalignment it is a hard
   negative. The loss's anchors are the scored proposals plus, in training, the GT boxes
   (``gt_anchors``); their candidates are sampled exactly as at inference.
3. **Soft attention with the loss's own softmax.** The fused instance feature is the
   attention-weighted sum of the candidates' values, the attention being the InfoNCE softmax
   (cosine similarity / ``temperature``) itself; with ``detach_attention`` (default) the
   detection loss trains the values and the fuser but not which candidate is picked, so the two
   losses cannot disagree about it. The weighted feature and one channel holding 1 - the null's
   weight are written at the LiDAR instance's footprint and concatenated with the camera and
   LiDAR BEVs before the ConvFuser, as in ``fusion=contrastalign``.

Shapes: B samples, N anchors (padded, ``valid``), K = number of offsets, D embedding width,
C_c / C_l camera / LiDAR BEV channels; BEV (B, C, H, W), rows = y; boxes in the augmented LiDAR
frame, ``(x, y, z, l, w, h, yaw, vx, vy)``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.config.choices import Oracle
from contrastalign.models.fusion.concat import ConvFuser
from contrastalign.models.fusion.contrastalign import ORACLE, _graph_anchor, _InstanceBase
from contrastalign.models.fusion.instances import (
    Proposals,
    RoIEmbedding,
    object_counterparts,
    pad_proposals,
    sample_roi_features,
)
from contrastalign.models.types import FusionOutput

__all__ = ["offset_grid", "identity_targets", "ContrastAlignLocalFusion"]


def offset_grid(radius: float, step: float) -> Tensor:
    """(K, 2) metric offsets ``step * (i, j)`` with ``|offset| <= radius``, the zero offset first,
    then by distance (ties row-major)."""
    if step <= 0 or radius < 0:
        raise ValueError(f"the offset grid needs step > 0 and radius >= 0, got step={step}, radius={radius}")
    n = int(math.floor(radius / step + 1e-9))
    r = torch.arange(-n, n + 1, dtype=torch.float64) * step
    gy, gx = torch.meshgrid(r, r, indexing="ij")
    off = torch.stack([gx.reshape(-1), gy.reshape(-1)], 1)
    d = off.norm(dim=1)
    keep = d <= radius + 1e-9
    off, d = off[keep], d[keep]
    order = sorted(range(len(off)), key=lambda i: (round(float(d[i]), 9), i))
    return off[order].float()


def identity_targets(
    cand_xy: Tensor, target_xy: Tensor, has_target: Tensor, sigma: float, reach: float
) -> Tensor:
    """Soft InfoNCE targets over K candidates + the null (last column), by identity.

    Args:
        cand_xy: (P, K, 2) the candidates' centres; target_xy: (P, 2) where each anchor's object
            lies in the camera BEV (its counterpart); has_target: (P,) bool, the anchor lies on
            an object whose counterpart is known.
        sigma: std (m) of the Gaussian over the candidates' distances to the counterpart; 0 puts
            all the mass on the nearest candidate.
        reach: a counterpart farther than this from every candidate has the null as target.
    Returns: (P, K + 1) rows summing to 1.
    """
    P, K = cand_xy.shape[:2]
    q = cand_xy.new_zeros(P, K + 1)
    if P == 0:
        return q
    d = (cand_xy - target_xy[:, None]).norm(dim=-1)  # (P, K)
    d = torch.where(torch.isfinite(d), d, torch.full_like(d, float("inf")))
    dmin, nearest = d.min(1)
    ok = has_target & (dmin <= reach)
    if sigma > 0:
        # exp(-d^2 / 2 sigma^2), shifted by the nearest distance for range (it cancels).
        w = torch.exp(-0.5 * (d**2 - dmin[:, None] ** 2) / sigma**2)
        w = torch.where(torch.isfinite(d), w, torch.zeros_like(w))
        w = w / w.sum(1, keepdim=True).clamp(min=1e-12)
    else:
        w = F.one_hot(nearest, K).to(q.dtype)
    q[:, :K] = torch.where(ok[:, None], w, torch.zeros_like(w))
    q[:, K] = (~ok).to(q.dtype)
    return q


class ContrastAlignLocalFusion(_InstanceBase):
    """``fusion=contrastalign_local`` (module docstring; these defaults are the config's, ``config/fusion.py``).

    Args:
        temperature: InfoNCE and attention temperature (the top-level knob).
        loss_weight: weight of ``loss_align`` (as ``fusion=contrastalign``'s: the official code's 0.1).
        search_radius: R, the offsets' reach in metres (chosen from the displacement that
            ``graphbev_code`` produces, ``docs/methods.md``); offset_step: the grid's pitch (m).
        score_threshold: LiDAR proposals scoring below it are not aligned (and write nothing).
        null_candidate: add the learned null candidate; label_sigma: the soft label's std (m).
        gt_anchors: add the GT boxes as anchors of the loss in training (fusion uses the
            proposals only, as at inference).
        assign_radius: a proposal lies on the GT object whose centre is nearest, within this (m).
        detach_attention: the fusion reads the attention without its gradient.
        heatmap_features: the RoI features of both sides also hold the 5-point samples of their
            proposal head's class heatmap (detached): what each branch thinks is at that place,
            so that an anchor can look for the candidate where the camera sees its class.
        oracle: ``none`` | ``candidate`` (the exact counterpart joins the candidates) | ``match``
            (the attention is forced onto it), evaluation only.
        camera_dropout: training-time dropout of the dense camera BEV into the fuser (the
            candidates are sampled from the whole map).
        embed_dim, embed_hidden, instance_channels, ...: as ``fusion=contrastalign``.
    """

    KNOBS = ("temperature",)

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        temperature: float = 0.1,
        loss_weight: float = 0.1,
        search_radius: float = 8.0,
        offset_step: float = 1.6,
        score_threshold: float = 0.1,
        null_candidate: bool = True,
        label_sigma: float = 0.8,
        gt_anchors: bool = True,
        assign_radius: float = 2.0,
        detach_attention: bool = True,
        heatmap_features: bool = False,
        embed_dim: int = 128,
        embed_hidden: int = 256,
        viz_score_threshold: float = 0.1,
        oracle: Oracle = Oracle.none,
        **kwargs,
    ):
        super().__init__(camera_channels, lidar_channels, **kwargs)
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if oracle not in ORACLE:
            raise ValueError(f"fusion.oracle must be one of {ORACLE}, got {oracle!r}")
        if label_sigma < 0 or assign_radius <= 0:
            raise ValueError(
                f"fusion.label_sigma must be >= 0 and assign_radius > 0, got {label_sigma}, {assign_radius}"
            )
        self.temperature, self.loss_weight = float(temperature), float(loss_weight)
        self.search_radius, self.offset_step = float(search_radius), float(offset_step)
        self.score_threshold = float(score_threshold)
        self.label_sigma, self.assign_radius = float(label_sigma), float(assign_radius)
        self.gt_anchors, self.detach_attention = bool(gt_anchors), bool(detach_attention)
        self.heatmap_features = bool(heatmap_features)
        # The proposal heads' class heatmaps (10 classes) join the sampled channels.
        heat = 10 if self.heatmap_features else 0
        self.viz_score_threshold = float(viz_score_threshold)
        self.oracle = oracle
        self.register_buffer("offsets", offset_grid(self.search_radius, self.offset_step), persistent=False)
        self.embed_dim = int(embed_dim)
        self.embed_lidar = RoIEmbedding(5 * (lidar_channels + heat), embed_dim, embed_hidden)
        self.embed_camera = RoIEmbedding(5 * (camera_channels + heat), embed_dim, embed_hidden)
        self.value_camera = nn.Linear(5 * (camera_channels + heat), self.instance_channels)
        self.null_embedding = (
            nn.Parameter(torch.randn(embed_dim) / math.sqrt(embed_dim)) if null_candidate else None
        )
        self.fuser = ConvFuser(
            camera_channels + lidar_channels + self.instance_channels + 1, self.out_channels
        )
        self.lidar_input = (int(camera_channels), int(camera_channels) + int(lidar_channels))

    @property
    def num_candidates(self) -> int:
        return int(self.offsets.shape[0])

    # ------------------------------------------------------------------ pieces
    def anchors(self, props: Proposals) -> Proposals:
        """The proposals that take part: valid and scoring at least ``score_threshold``."""
        valid = props.valid & (props.scores >= self.score_threshold)
        return Proposals(props.boxes, props.scores, props.labels, valid, props.from_gt)

    def candidate_boxes(self, boxes: Tensor, extra_xy: Tensor | None = None) -> Tensor:
        """(B, N, K [+1], 9): each anchor box moved by every offset (and to ``extra_xy`` (B, N, 2))."""
        cand = boxes[:, :, None, :].expand(*boxes.shape[:2], self.num_candidates, boxes.shape[-1]).clone()
        cand[..., :2] = cand[..., :2] + self.offsets.to(boxes.dtype)
        if extra_xy is not None:
            extra = boxes[:, :, None, :].clone()
            extra[..., :2] = extra_xy[:, :, None, :].to(boxes.dtype)
            cand = torch.cat([cand, extra], 2)
        return cand

    def sampled(self, bev: Tensor, heatmap: Tensor | None) -> Tensor:
        """The map the RoI features are sampled from: the BEV (B, C, H, W), with the head's class
        heatmap (B, 10, H / s, W / s) resampled onto it (bilinear; the same extent) when
        ``heatmap_features``."""
        if not self.heatmap_features or heatmap is None:
            return bev
        if heatmap.shape[-2:] != bev.shape[-2:]:
            heatmap = F.interpolate(heatmap, size=bev.shape[-2:], mode="bilinear", align_corners=False)
        return torch.cat([bev, heatmap.to(bev.dtype)], 1)

    def candidate_features(self, camera_bev: Tensor, cand: Tensor) -> tuple[Tensor, Tensor]:
        """Embeddings (B, N, K', D) and values (B, N, K', C_inst) of the candidates (B, N, K', 9),
        sampled from ``camera_bev`` (the ``sampled`` map)."""
        B, N, K = cand.shape[:3]
        f = sample_roi_features(
            camera_bev, cand.reshape(B, N * K, cand.shape[-1]), self.grid
        )  # (B, N K, 5 C_c)
        z = self.embed_camera(f).reshape(B, N, K, self.embed_dim)
        v = self.value_camera(f).reshape(B, N, K, self.instance_channels)
        return z, v

    def logits(self, z_l: Tensor, z_c: Tensor) -> Tensor:
        """(B, N, K' [+1 null]) cosine similarities / temperature of each anchor to its candidates."""
        a = F.normalize(z_l, dim=-1)
        s = torch.einsum("bnd,bnkd->bnk", a, F.normalize(z_c, dim=-1))
        if self.null_embedding is not None:
            s_null = a @ F.normalize(self.null_embedding, dim=0)
            s = torch.cat([s, s_null[..., None]], -1)
        return s / self.temperature

    def object_of(self, boxes: Tensor, valid: Tensor, batch) -> tuple[Tensor, Tensor]:
        """Each anchor's object: (counterpart xy (B, N, 2), has (B, N) bool), on the nearest GT
        centre within ``assign_radius`` whose counterpart is known."""
        return object_counterparts(boxes, valid, batch, self.assign_radius)

    # ------------------------------------------------------------------ forward
    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        preds_l = self.lidar_instance(lidar_bev)
        preds_c = self.camera_instance(camera_bev)
        props_l = self.anchors(self.lidar_instance.proposals(preds_l))
        props_c = self.camera_instance.proposals(preds_c)
        losses: dict[str, Tensor] = {}
        stats: dict[str, float] = {}
        rois = props_l
        if self.training:
            losses.update(self._proposal_losses(preds_l, preds_c, batch))
            if self.gt_anchors:
                rois = pad_proposals(props_l, batch.gt_boxes, batch.gt_labels)
        n = props_l.num  # the proposals come first in rois
        oracle_xy = None
        if self.oracle != "none" and not self.training:
            oracle_xy, oracle_ok = self.object_of(props_l.boxes, props_l.valid, batch)
        cand = self.candidate_boxes(rois.boxes, None)
        if oracle_xy is not None:
            cand = self.candidate_boxes(
                rois.boxes, torch.where(oracle_ok[..., None], oracle_xy, rois.boxes[..., :2])
            )
        lidar_map = self.sampled(lidar_bev, preds_l["heatmap"])
        z_l = self.embed_lidar(sample_roi_features(lidar_map, rois.boxes, self.grid))  # (B, N', D)
        z_c, v_c = self.candidate_features(self.sampled(camera_bev, preds_c["heatmap"]), cand)
        logits = self.logits(z_l, z_c)  # (B, N', K' [+1])
        K = self.num_candidates
        if oracle_xy is not None:
            # The oracle's candidate takes part only where the anchor lies on an object.
            col = torch.zeros_like(logits, dtype=torch.bool)
            col[..., K] = ~oracle_ok
            logits = logits.masked_fill(col, float("-inf"))
        if self.training:
            loss, stats = self.identity_loss(logits, cand[..., :2], rois, batch)
            losses["loss_align"] = self.loss_weight * loss
        attn = torch.softmax(logits[:, :n], -1)
        if self.oracle == "match" and oracle_xy is not None:
            forced = F.one_hot(torch.full_like(props_l.labels, K), attn.shape[-1]).to(attn.dtype)
            attn = torch.where(oracle_ok[..., None], forced, attn)
        if self.detach_attention:
            attn = attn.detach()
        n_cand = v_c.shape[2]
        gathered = torch.einsum("bnk,bnkc->bnc", attn[..., :n_cand], v_c[:, :n])  # null's value: 0
        confidence = attn[..., :n_cand].sum(-1)  # 1 - the null's weight
        weight = props_l.valid.to(gathered.dtype)
        gathered = gathered + _graph_anchor(v_c, z_l, z_c)
        values = torch.cat([gathered, confidence[..., None]], -1) * weight[..., None]
        fused = self._fuse([camera_bev, lidar_bev], [(values, props_l.boxes, weight)])
        viz: dict = {}
        if self.want_viz:
            viz["instances"] = self._viz(props_l, props_c, cand[:, :n, :, :2], attn, logits[:, :n], batch)
        return FusionOutput(bev=fused, losses=losses, viz=viz, stats=stats)

    def identity_loss(
        self, logits: Tensor, cand_xy: Tensor, rois: Proposals, batch
    ) -> tuple[Tensor, dict[str, float]]:
        """InfoNCE of every valid anchor over its candidates + null against the identity targets.

        logits (B, N', K + 1), cand_xy (B, N', K, 2). Returns the mean loss and its diagnostics:
        ``align/positives`` (anchors whose target is a candidate, not the null),
        ``align/gt_positive_share`` (0: the camera side is never a GT RoI), ``align/margin``
        (mean cosine similarity of the positive candidate minus the best of the others that are
        not its neighbours: those carrying < 1 % of its label mass, and the null) and
        ``align/top1`` (the share of positives whose highest-weighted candidate lies within
        ``assign_radius`` of the counterpart).
        """
        K = self.num_candidates
        target_xy, has = self.object_of(rois.boxes, rois.valid, batch)
        # A GT anchor is its own object.
        gt_rows = rois.from_gt & rois.valid
        if gt_rows.any():
            for b in range(len(gt_rows)):
                k = int(gt_rows[b].sum())
                if k:
                    cp = batch.counterparts(b).to(target_xy.device, target_xy.dtype)[:, :2]
                    target_xy[b, gt_rows[b]] = cp
                    has[b, gt_rows[b]] = torch.isfinite(cp).all(1)
        valid = rois.valid
        sel = valid.reshape(-1)
        lg = logits.reshape(-1, logits.shape[-1])[sel]
        cxy = cand_xy.reshape(-1, K, 2)[sel]
        q = identity_targets(
            cxy, target_xy.reshape(-1, 2)[sel], has.reshape(-1)[sel], self.label_sigma, self.offset_step
        )
        if self.null_embedding is None:
            keep = q[:, K] == 0
            lg, q, cxy = lg[keep, :K], q[keep, :K], cxy[keep]
        if len(lg) == 0:
            return logits.sum() * 0.0, {"align/positives": 0.0}
        loss = -(q * torch.log_softmax(lg, -1)).sum(-1).mean()
        with torch.no_grad():
            pos = q[:, :K].sum(1) > 0
            stats = {"align/positives": float(pos.sum()), "align/gt_positive_share": 0.0}
            if pos.any():
                qp, sp = q[pos, :K], lg[pos] * self.temperature
                best = qp.argmax(1)
                s_pos = sp.gather(1, best[:, None]).squeeze(1)
                others = qp < 0.01 * qp.max(1, keepdim=True).values
                if sp.shape[1] > K:  # the null is a negative of every positive
                    others = torch.cat([others, torch.ones_like(others[:, :1])], 1)
                s_neg = sp.masked_fill(~others, float("-inf")).max(1).values
                ok = torch.isfinite(s_neg)
                if ok.any():
                    stats["align/margin"] = float((s_pos[ok] - s_neg[ok]).mean())
                top = sp[:, :K].argmax(1)
                txy = target_xy.reshape(-1, 2)[sel]
                if self.null_embedding is None:
                    txy = txy[keep]
                d = (cxy[pos].gather(1, top[:, None, None].expand(-1, 1, 2)).squeeze(1) - txy[pos]).norm(
                    dim=-1
                )
                stats["align/top1"] = float((d <= self.assign_radius).float().mean())
        return loss, stats

    @torch.no_grad()
    def _viz(self, props_l: Proposals, props_c: Proposals, cand_xy, attn, logits, batch) -> list[dict]:
        """Per sample, NumPy, in the layout ``viz/rerun.py:log_instances`` and
        ``evaluation/matches.py`` read: the aligned LiDAR proposals scoring at least
        ``viz_score_threshold``, the camera proposals doing so, each LiDAR proposal's candidates
        (``candidate_xy`` (N, K', 2)), its match (``match_slot``: the highest-weighted
        candidate, -1 where the null outweighs every candidate) and that weight
        (``similarity``); in training also the identity targets as positives and the five
        most similar other candidates as negatives."""
        out = []
        n_cand = cand_xy.shape[2]
        if self.training:
            target_xy, has = self.object_of(props_l.boxes, props_l.valid, batch)
        for b in range(props_l.boxes.shape[0]):
            keep = props_l.valid[b] & (props_l.scores[b] >= self.viz_score_threshold)
            keep_c = props_c.valid[b] & (props_c.scores[b] >= self.viz_score_threshold)
            a = attn[b, keep].float()
            w, slot = (
                a[:, :n_cand].max(1)
                if n_cand
                else (a.new_zeros(len(a)), a.new_zeros(len(a), dtype=torch.long))
            )
            null_w = a[:, n_cand] if a.shape[1] > n_cand else torch.zeros_like(w)
            slot = torch.where(w >= null_w, slot, torch.full_like(slot, -1))
            entry = {
                "lidar_boxes": props_l.boxes[b, keep].cpu().numpy(),
                "lidar_scores": props_l.scores[b, keep].cpu().numpy(),
                "camera_boxes": props_c.boxes[b, keep_c].cpu().numpy(),
                "camera_scores": props_c.scores[b, keep_c].cpu().numpy(),
                "candidate_xy": cand_xy[b, keep].float().cpu().numpy(),
                "match_slot": slot.cpu().numpy(),
                "similarity": torch.where(slot >= 0, w, torch.zeros_like(w)).cpu().numpy(),
                "null_weight": null_w.cpu().numpy(),
            }
            if self.training:
                tgt = torch.where(has[b, :, None], target_xy[b], torch.full_like(target_xy[b], float("nan")))
                entry["train_lidar_xy"] = props_l.boxes[b, keep, :2].float().cpu().numpy()
                entry["train_positive_xy"] = tgt[keep].float().cpu().numpy()
                s = logits[b, keep, :n_cand].float()
                far = (cand_xy[b, keep] - tgt[keep][:, None]).norm(dim=-1) > self.assign_radius
                far = torch.where(torch.isnan(far.float()), torch.ones_like(far), far)
                top = s.masked_fill(~far, float("-inf")).topk(min(5, n_cand), dim=1)
                neg = cand_xy[b, keep].gather(1, top.indices[..., None].expand(-1, -1, 2)).float()
                neg = torch.where(
                    torch.isfinite(top.values)[..., None], neg, torch.full_like(neg, float("nan"))
                )
                entry["train_negative_xy"] = neg.cpu().numpy()
            out.append(entry)
        return out
