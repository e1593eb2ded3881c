"""ContrastAlign's InstanceFusion (Section 4.3, Algorithm 1), and the ``instances_only`` ablation.

Per sample, with N LiDAR proposals (L-Instance) and M camera proposals (C-Instance):

Training (the contrastive loss):
1. ``IoU = rotated BEV IoU (N x M)`` (Eq. 7: ``f_IoU(B_C, B_L)``).
2. A positive pair is a LiDAR proposal and the camera proposal with which it has its best IoU,
   when that IoU > ``tau`` (Eq. 7-8).
3. Its negatives are the ``k`` camera proposals nearest in BEV to the positive camera proposal,
   excluding itself (Eq. 9-10; "we select the K nearest neighboring instance features around
   the camera positive samples as negative samples"). Camera proposals that overlap the positive
   one with IoU > ``tau`` are duplicates of the same object and are not used as negatives (a
   choice the paper leaves open; docs/methods.md).
4. InfoNCE over cosine similarities with temperature ``temperature``. ``loss_form="infonce"``
   (default): the denominator holds the positive and the k negatives (standard InfoNCE);
   ``loss_form="eq10"``: the paper's Eq. 10 as printed, negatives only in the denominator.

Training and inference (the retrieval, the same path in both):
5. Each LiDAR proposal takes its ``k`` nearest camera proposals by BEV centre distance and their
   cosine similarities; the most similar one above ``match_threshold`` is its aligned camera
   instance ("LiDAR instance features calculate similarity scores with K neighboring camera
   instances and select the instance feature with the highest score").
6. The aligned camera instance's RoI feature, projected to ``instance_channels`` and scaled by
   the similarity, is written into a BEV tensor at the *LiDAR* instance's footprint (an oriented
   Gaussian, ``instances.splat_instances``), plus one channel holding the similarity. That tensor
   is concatenated with the camera and LiDAR BEVs before the ConvFuser ("positive samples are
   concatenated with the BEV features along the channel dimensions").

GT boxes may be added to both proposal sets in training (``gt_rois``; jittered for the camera
set) so that the contrastive loss has positives before the proposal heads are trained. They are
used for the loss only: retrieval and fusion use the predicted proposals, as at inference.

The oracle (``oracle``, evaluation only; ``docs/methods.md``): each LiDAR proposal on a GT
object is also offered that object's true camera counterpart (``Batch.counterparts``), an RoI at
the place where the camera branch put the object: ``candidate`` adds it to the K candidates,
``match`` forces the match to it with weight 1. That is the ceiling of what retrieval can give.

Speed (``docs/benchmarks.md``; the results are the same to float rounding):
- one RoI-feature and embedding pass serves both the loss and the retrieval: the GT RoIs are
  appended after the predicted proposals, so the retrieval reads the first rows;
- the fuser's 3 x 3 convolution is split by input channels: the dense part runs on
  ``cat([camera_bev, lidar_bev])`` and the instance channels, zero outside the footprints, are
  convolved on the footprints only (``instances.conv_splat_instances``; ``instance_conv="dense"``
  restores the plain ``fuser(cat([camera, lidar, instances]))`` for comparison).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from contrastalign.config.choices import InstanceConv, LossForm, Oracle
from contrastalign.geometry.grid import BEVGrid
from contrastalign.geometry.iou import rotated_iou_bev
from contrastalign.models.fusion.concat import ConvFuser, Fusion, check_dropout, drop_camera
from contrastalign.models.fusion.instances import (
    ProposalHead,
    Proposals,
    RoIEmbedding,
    conv_splat_instances,
    object_counterparts,
    pad_proposals,
    sample_roi_features,
    splat_instances,
)
from contrastalign.models.types import FusionOutput

__all__ = [
    "positive_pairs",
    "knn_negatives",
    "info_nce",
    "retrieve",
    "oracle_rois",
    "ORACLE",
    "ContrastAlignFusion",
    "InstancesOnlyFusion",
]


# ----------------------------------------------------------------------------- pure functions
def positive_pairs(lidar_boxes: Tensor, camera_boxes: Tensor, tau: float) -> tuple[Tensor, Tensor, Tensor]:
    """Eq. 7: for each LiDAR box its best-IoU camera box, kept when IoU > tau.

    Args: lidar_boxes (N, >=7), camera_boxes (M, >=7) (valid boxes only).
    Returns: (lidar index (P,), camera index (P,), IoU (P,)) with P <= N.
    """
    N, M = len(lidar_boxes), len(camera_boxes)
    dev = lidar_boxes.device
    if N == 0 or M == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        return e, e, torch.zeros(0, device=dev)
    iou = rotated_iou_bev(lidar_boxes.detach().float(), camera_boxes.detach().float())  # (N, M)
    best, j = iou.max(dim=1)
    keep = best > tau
    i = torch.arange(N, device=dev)[keep]
    return i, j[keep], best[keep]


def knn_negatives(camera_xy: Tensor, anchor: Tensor, k: int, exclude: Tensor | None = None) -> Tensor:
    """Eq. 9: the k camera proposals nearest (BEV centre distance) to each anchor camera proposal,
    excluding the anchor itself and any ``exclude``d proposal.

    Args:
        camera_xy: (M, 2) centres; anchor: (P,) indices into them; exclude: (P, M) bool or None.
    Returns: (P, k) indices, -1 where fewer than k candidates exist (nearest first).
    """
    P, M = len(anchor), len(camera_xy)
    if P == 0 or k <= 0:
        return torch.full((P, max(k, 0)), -1, dtype=torch.long, device=camera_xy.device)
    d = torch.cdist(camera_xy[anchor].float(), camera_xy.float())  # (P, M)
    d[torch.arange(P, device=d.device), anchor] = float("inf")
    if exclude is not None:
        d = d.masked_fill(exclude, float("inf"))
    kk = min(k, M)
    dist, idx = d.topk(kk, dim=1, largest=False)
    idx = torch.where(torch.isfinite(dist), idx, torch.full_like(idx, -1))
    if kk < k:
        idx = torch.cat([idx, torch.full((P, k - kk), -1, dtype=torch.long, device=idx.device)], 1)
    return idx


def info_nce(
    z_l: Tensor, z_pos: Tensor, z_neg: Tensor, neg_valid: Tensor, temperature: float, form: str = "infonce"
) -> Tensor:
    """Mean InfoNCE over P positive pairs, on cosine similarities / temperature.

    Args:
        z_l: (P, D) LiDAR embeddings; z_pos: (P, D) their positive camera embeddings;
        z_neg: (P, K, D) negative camera embeddings; neg_valid: (P, K) bool.
        form: ``infonce``: -log(e^s+ / (e^s+ + sum e^s-)); ``eq10``: -log(e^s+ / sum e^s-)
            (the paper's Eq. 10; pairs without any valid negative are skipped there).
    Returns: a scalar (0 with a graph when P = 0).
    """
    if z_l.shape[0] == 0:
        return z_l.sum() * 0.0
    zl = F.normalize(z_l, dim=-1)
    s_pos = (zl * F.normalize(z_pos, dim=-1)).sum(-1) / temperature  # (P,)
    s_neg = torch.einsum("pd,pkd->pk", zl, F.normalize(z_neg, dim=-1)) / temperature  # (P, K)
    s_neg = s_neg.masked_fill(~neg_valid, float("-inf"))
    if form == "infonce":
        logits = torch.cat([s_pos[:, None], s_neg], 1)
        return (torch.logsumexp(logits, 1) - s_pos).mean()
    if form == "eq10":
        has = neg_valid.any(1)
        if not has.any():
            return z_l.sum() * 0.0
        return (torch.logsumexp(s_neg[has], 1) - s_pos[has]).mean()
    raise ValueError(f"loss_form must be 'infonce' or 'eq10', got {form!r}")


def retrieve(
    z_l: Tensor, z_c: Tensor, lidar_xy: Tensor, camera_xy: Tensor, k: int, threshold: float
) -> tuple[Tensor, Tensor, Tensor]:
    """For each LiDAR instance: its k nearest camera instances (BEV centre distance), cosine
    similarities, and the best one above ``threshold``.

    Args: z_l (N, D), z_c (M, D), lidar_xy (N, 2), camera_xy (M, 2), valid instances only.
    Returns: (match (N,) camera index or -1, similarity (N,) of the match (0 if none),
        candidates (N, k) indices, -1 padded).
    """
    N, M = len(z_l), len(z_c)
    dev = z_l.device
    if N == 0 or M == 0 or k <= 0:
        return (
            torch.full((N,), -1, dtype=torch.long, device=dev),
            z_l.new_zeros(N),
            torch.full((N, max(k, 0)), -1, dtype=torch.long, device=dev),
        )
    kk = min(k, M)
    d = torch.cdist(lidar_xy.float(), camera_xy.float())
    _, cand = d.topk(kk, dim=1, largest=False)  # (N, kk)
    sims = torch.einsum("nd,nkd->nk", F.normalize(z_l, dim=-1), F.normalize(z_c, dim=-1)[cand])
    best, pos = sims.max(dim=1)
    match = torch.gather(cand, 1, pos[:, None]).squeeze(1)
    ok = best > threshold
    match = torch.where(ok, match, torch.full_like(match, -1))
    sim = torch.where(ok, best, torch.zeros_like(best))
    if kk < k:
        cand = torch.cat([cand, torch.full((N, k - kk), -1, dtype=torch.long, device=dev)], 1)
    return match, sim, cand


def _graph_anchor(*tensors: Tensor) -> Tensor:
    """A zero that depends on ``tensors``: added where a batch has no match (or no positive), it
    keeps every parameter in the autograd graph, which DistributedDataParallel requires."""
    return sum(t.sum() for t in tensors) * 0.0


def _jitter_boxes(boxes: Tensor, centre_std: float, size_std: float, yaw_std: float) -> Tensor:
    out = boxes.clone()
    out[:, :2] += torch.randn_like(out[:, :2]) * centre_std
    out[:, 3:6] *= torch.exp(torch.randn_like(out[:, 3:6]) * size_std)
    out[:, 6] += torch.randn_like(out[:, 6]) * yaw_std
    return out


# The oracle evaluation: none | candidate (the true counterpart joins the candidates) | match
# (the match is forced to it).
ORACLE = ("none", "candidate", "match")


def oracle_rois(lidar_boxes: Tensor, valid: Tensor, batch, radius: float) -> tuple[Tensor, Tensor]:
    """Each LiDAR proposal's oracle RoI: its box moved to the camera counterpart of the GT object
    it lies on (``instances.object_counterparts``).

    Args: lidar_boxes (B, N, >=7), valid (B, N). Returns: (boxes (B, N, 9) at the counterparts,
        ok (B, N) bool: on an object whose counterpart is known).
    """
    xy, ok = object_counterparts(lidar_boxes, valid, batch, radius)
    boxes = lidar_boxes.clone()
    boxes[..., :2] = torch.where(ok[..., None], xy, boxes[..., :2])
    return boxes, ok


# ----------------------------------------------------------------------------- modules
INSTANCE_CONV = ("sparse", "dense")


class _InstanceBase(Fusion):
    """Shared by ContrastAlign and instances_only: the two proposal heads, RoI features and the
    fuser over the BEVs plus the splatted instance channels.

    ``instance_conv``: ``sparse`` (default) convolves the instance channels on their footprints
    only; ``dense`` splats them into (B, C, H, W) maps and runs the fuser on the concatenation.
    Both give the same output to float rounding; ``benchmarks/contrastalign_overhead.py`` times them.
    ``camera_dropout``: training-time dropout of the dense camera BEV into the fuser
    (``concat.drop_camera``); the instance path keeps reading the whole camera BEV.
    """

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        out_channels: int = 256,
        xbound: Sequence[float] = (-54.0, 54.0, 0.6),
        ybound: Sequence[float] = (-54.0, 54.0, 0.6),
        num_proposals: int = 200,
        peak_kernel: int = 5,
        proposal_channels: int = 64,
        instance_channels: int = 64,
        instance_loss_weight: float = 1.0,
        splat_sigma_scale: float = 0.5,
        splat_radius_cells: int = 4,
        proposal_stride: int = 1,
        instance_conv: InstanceConv = InstanceConv.sparse,
        camera_dropout: float = 0.0,
    ):
        super().__init__()
        self.camera_dropout = check_dropout(camera_dropout)
        if instance_conv not in INSTANCE_CONV:
            raise ValueError(f"instance_conv must be one of {INSTANCE_CONV}, got {instance_conv!r}")
        self.instance_conv = instance_conv
        self.grid = BEVGrid.from_bounds(xbound, ybound)
        self.out_channels = int(out_channels)
        kw = dict(
            num_proposals=num_proposals,
            peak_kernel=peak_kernel,
            shared_channels=proposal_channels,
            head_channels=proposal_channels,
            stride=proposal_stride,
        )
        self.lidar_instance = ProposalHead(lidar_channels, xbound, ybound, **kw)  # L-Instance
        self.camera_instance = ProposalHead(camera_channels, xbound, ybound, **kw)  # C-Instance
        self.instance_loss_weight = float(instance_loss_weight)
        self.instance_channels = int(instance_channels)
        self.splat_sigma_scale = float(splat_sigma_scale)
        self.splat_radius_cells = int(splat_radius_cells)

    def _proposal_losses(self, preds_l, preds_c, batch) -> dict[str, Tensor]:
        out = {}
        # Both heads work on one grid: their heatmap targets are drawn once.
        shared = None
        if self.lidar_instance.same_targets(self.camera_instance):
            shared = self.lidar_instance.head.targets(batch, preds_l["heatmap_logits"].device)
        for name, head, preds in (
            ("lidar_instance", self.lidar_instance, preds_l),
            ("camera_instance", self.camera_instance, preds_c),
        ):
            for k, v in head.loss(preds, batch, shared).items():
                out[f"loss_{name}_{k.removeprefix('loss_')}"] = self.instance_loss_weight * v
        return out

    def _splat(self, values: Tensor, boxes: Tensor, weights: Tensor) -> Tensor:
        return splat_instances(
            values, boxes, weights, self.grid, self.splat_sigma_scale, self.splat_radius_cells
        )

    def _fuse(self, dense: list[Tensor], instances: list[tuple[Tensor, Tensor, Tensor]]) -> Tensor:
        """``fuser(cat([*dense, *splats]))``, where ``splats[i] = splat_instances(*instances[i])``.

        Args: dense: (B, C_j, H, W) BEVs; instances: (values (B, N, C_i), boxes (B, N, >=7),
            weights (B, N)) per instance set. Returns (B, out_channels, H, W).
        """
        # dense[0] is the camera BEV: only its way into the fuser is dropped.
        dense = [drop_camera(dense[0], self.camera_dropout, self.training), *dense[1:]]
        if self.instance_conv == "dense":
            return self.fuser(torch.cat([*dense, *(self._splat(*t) for t in instances)], 1))
        conv, bn, relu = self.fuser
        x = torch.cat(dense, 1)
        c0 = x.shape[1]
        # The fuser's conv has no bias, so it splits into a sum over its input-channel blocks.
        y = F.conv2d(x, conv.weight[:, :c0], None, conv.stride, conv.padding)
        for values, boxes, weights in instances:
            c1 = c0 + values.shape[-1]
            y = y + conv_splat_instances(
                values,
                boxes,
                weights,
                self.grid,
                conv.weight[:, c0:c1],
                self.splat_sigma_scale,
                self.splat_radius_cells,
            )
            c0 = c1
        return relu(bn(y))


class ContrastAlignFusion(_InstanceBase):
    """``fusion=contrastalign``: L-/C-Instance + InstanceFusion + ConvFuser.

    Args (these defaults are the config's: ``config/fusion.py`` generates its schema from them):
        tau: BEV IoU threshold for positives (Eq. 7; Table 7's best 0.1, Algorithm 1 prints 0.2).
            The top-level knob ``tau`` (``conf/fusion/contrastalign.yaml`` interpolates it).
        k: nearest camera instances (negatives, Eq. 9, and retrieval candidates; Table 8's best
            8). The top-level knob ``k``.
        temperature: InfoNCE temperature (Eq. 1's symbol; the paper gives no value). The
            top-level knob ``temperature``.
        loss_weight: weight of the contrastive loss (the official code's commented-out 0.1; the
            paper gives none).
        loss_form: ``infonce`` (positive + K negatives in the denominator) | ``eq10`` (the
            paper's Eq. 10 as printed).
        match_threshold: minimum cosine similarity for a retrieval match.
        num_proposals: top-N proposals per head (not given in the paper; TransFusion's 200 queries).
        peak_kernel: the "stacked max pool" peak selection: two 3x3 pools = one 5x5 (no NMS).
        instance_channels: channels of the aligned-instance BEV (+1 similarity channel).
        splat_sigma_scale: the Gaussian footprint's std as a share of the half-length / half-width.
        embed_dim, embed_hidden: the contrastive space and the RoI MLPs' width.
        gt_rois: add GT boxes to both proposal sets in training (loss only); camera GT RoIs are
            jittered by ``gt_roi_jitter`` (centre std m, log-size std, yaw std rad).
        instance_conv: ``sparse`` | ``dense`` (see ``_InstanceBase``; same result).
        oracle: ``none`` | ``candidate`` | ``match`` (evaluation only; see the module docstring),
            with ``oracle_radius`` (m) deciding which GT object a LiDAR proposal lies on.
    """

    KNOBS = ("tau", "k", "temperature")

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        tau: float = 0.1,
        k: int = 8,
        temperature: float = 0.1,
        loss_weight: float = 0.1,
        loss_form: LossForm = LossForm.infonce,
        match_threshold: float = 0.3,
        embed_dim: int = 128,
        embed_hidden: int = 256,
        gt_rois: bool = True,
        gt_roi_jitter: Sequence[float] = (0.3, 0.05, 0.05),
        viz_score_threshold: float = 0.1,
        oracle: Oracle = Oracle.none,
        oracle_radius: float = 2.0,
        **kwargs,
    ):
        super().__init__(camera_channels, lidar_channels, **kwargs)
        if oracle not in ORACLE:
            raise ValueError(f"fusion.oracle must be one of {ORACLE}, got {oracle!r}")
        self.oracle, self.oracle_radius = oracle, float(oracle_radius)
        if loss_form not in ("infonce", "eq10"):
            raise ValueError(f"fusion.loss_form must be 'infonce' or 'eq10', got {loss_form!r}")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.tau, self.k, self.temperature = float(tau), int(k), float(temperature)
        self.loss_weight, self.loss_form = float(loss_weight), loss_form
        self.match_threshold = float(match_threshold)
        self.gt_rois = bool(gt_rois)
        self.gt_roi_jitter = tuple(float(v) for v in gt_roi_jitter)
        self.viz_score_threshold = float(viz_score_threshold)
        self.embed_lidar = RoIEmbedding(5 * lidar_channels, embed_dim, embed_hidden)
        self.embed_camera = RoIEmbedding(5 * camera_channels, embed_dim, embed_hidden)
        self.value_camera = nn.Linear(5 * camera_channels, self.instance_channels)
        self.fuser = ConvFuser(
            camera_channels + lidar_channels + self.instance_channels + 1, self.out_channels
        )
        self.lidar_input = (int(camera_channels), int(camera_channels) + int(lidar_channels))

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        preds_l = self.lidar_instance(lidar_bev)
        preds_c = self.camera_instance(camera_bev)
        props_l = self.lidar_instance.proposals(preds_l)
        props_c = self.camera_instance.proposals(preds_c)
        losses: dict[str, Tensor] = {}
        stats: dict[str, float] = {}
        train_viz: list | None = None
        rois_l, rois_c = props_l, props_c
        if self.training:
            losses.update(self._proposal_losses(preds_l, preds_c, batch))
            if self.gt_rois:
                rois_l, rois_c = self.training_rois(props_l, props_c, batch)
        # One RoI pass for the loss (every RoI) and the retrieval (the predicted proposals, which
        # come first in rois_*): grid sampling and the MLPs work row by row.
        f_l = sample_roi_features(lidar_bev, rois_l.boxes, self.grid)  # (B, N', 5 C_l)
        f_c = sample_roi_features(camera_bev, rois_c.boxes, self.grid)  # (B, M', 5 C_c)
        z_l_all, z_c_all = self.embed_lidar(f_l), self.embed_camera(f_c)
        if self.training:
            loss, stats, train_viz = self.contrastive_loss(rois_l, rois_c, z_l_all, z_c_all)
            losses["loss_align"] = self.loss_weight * loss

        # Retrieval + fusion on the predicted proposals (identical in training and inference).
        z_l, z_c = z_l_all[:, : props_l.num], z_c_all[:, : props_c.num]
        v_c = self.value_camera(f_c[:, : props_c.num])  # (B, M, C_inst)
        oracle = None
        if self.oracle != "none" and not self.training:
            o_boxes, o_ok = oracle_rois(props_l.boxes, props_l.valid, batch, self.oracle_radius)
            f_o = sample_roi_features(camera_bev, o_boxes, self.grid)
            oracle = (self.embed_camera(f_o), self.value_camera(f_o), o_ok, o_boxes[..., :2])
        gathered, weight, matches = self.retrieval(props_l, props_c, z_l, z_c, v_c, oracle)
        gathered = gathered + _graph_anchor(v_c, z_l, z_c)
        values = torch.cat([gathered * weight[..., None], weight[..., None]], -1)
        fused = self._fuse([camera_bev, lidar_bev], [(values, props_l.boxes, (weight > 0).to(weight.dtype))])
        viz: dict = {}
        if self.want_viz:
            viz["instances"] = self._viz(props_l, props_c, matches, train_viz)
        return FusionOutput(bev=fused, losses=losses, viz=viz, stats=stats)

    def training_rois(self, props_l: Proposals, props_c: Proposals, batch) -> tuple[Proposals, Proposals]:
        """The proposals with each sample's GT boxes appended (jittered by ``gt_roi_jitter`` for
        the camera set): the loss's RoIs. The first ``props.num`` rows stay the proposals."""
        dev = props_c.boxes.device
        cam_gt = [
            _jitter_boxes(torch.nan_to_num(g.to(dev).float()), *self.gt_roi_jitter) for g in batch.gt_boxes
        ]
        return (
            pad_proposals(props_l, batch.gt_boxes, batch.gt_labels),
            pad_proposals(props_c, cam_gt, batch.gt_labels),
        )

    def retrieval(
        self, props_l: Proposals, props_c: Proposals, z_l: Tensor, z_c: Tensor, v_c: Tensor, oracle=None
    ) -> tuple[Tensor, Tensor, list]:
        """Per sample, ``retrieve`` among the valid proposals.

        Args: z_l (B, N, D), z_c (B, M, D) embeddings and v_c (B, M, C_inst) values of the proposals;
            oracle: None, or (z_o (B, N, D), v_o (B, N, C_inst), ok (B, N), xy (B, N, 2)), each
            LiDAR proposal's oracle candidate (``oracle_rois``).
        Returns: (gathered (B, N, C_inst) the matched camera values (0 without a match), weight
            (B, N) their similarities (0 without a match), per-sample (li, ci, match, sim, cand,
            oracle_xy (n, 2) NaN where none, took_oracle (n,) bool)).
        """
        B, N = props_l.scores.shape
        gathered = v_c.new_zeros(B, N, self.instance_channels)
        weight = v_c.new_zeros(B, N)
        matches = []
        for b in range(B):
            li = props_l.valid[b].nonzero().squeeze(1)
            ci = props_c.valid[b].nonzero().squeeze(1)
            match, sim, cand = retrieve(
                z_l[b, li],
                z_c[b, ci],
                props_l.boxes[b, li, :2],
                props_c.boxes[b, ci, :2],
                self.k,
                self.match_threshold,
            )
            ok = match >= 0
            gathered[b, li[ok]] = v_c[b, ci[match[ok]]]
            weight[b, li[ok]] = sim[ok]
            o_xy = torch.full((len(li), 2), float("nan"), device=z_l.device)
            took = torch.zeros(len(li), dtype=torch.bool, device=z_l.device)
            if oracle is not None:
                z_o, v_o, o_ok, xy = oracle
                has = o_ok[b, li]
                o_xy = torch.where(has[:, None], xy[b, li].float(), o_xy)
                s_o = F.cosine_similarity(z_l[b, li], z_o[b, li], dim=-1)
                if self.oracle == "match":
                    took, w = has, torch.ones_like(s_o)
                else:  # candidate: it competes with the K candidates by similarity
                    took, w = has & (s_o > self.match_threshold) & (s_o > sim), s_o
                gathered[b, li[took]] = v_o[b, li[took]]
                weight[b, li[took]] = w[took]
                match = torch.where(took, torch.full_like(match, -1), match)
                sim = torch.where(took, w, sim)
            matches.append((li, ci, match, sim, cand, o_xy, took))
        return gathered, weight, matches

    def contrastive_loss(
        self, rois_l: Proposals, rois_c: Proposals, z_l_all: Tensor, z_c_all: Tensor
    ) -> tuple[Tensor, dict[str, float], list]:
        """Eq. 7-10 over the valid RoIs of every sample: IoU > tau positives, K nearest negatives,
        InfoNCE. z_l_all (B, N', D), z_c_all (B, M', D): the RoIs' embeddings.

        Returns: (the loss, its diagnostics, per-sample (anchor xy (P, 2), positive xy (P, 2),
        negative xy (P, k, 2), NaN padded) for the training visualisation). The diagnostics:
        ``align/positives`` (pairs in the batch), ``align/gt_positive_share`` (the share of
        camera positives that are GT RoIs) and ``align/margin`` (mean over pairs of the cosine
        similarity of the positive minus the largest of its negatives')."""
        zl, zp, zn, nv = [], [], [], []
        from_gt = []
        train_viz = []
        for b in range(len(z_l_all)):
            li = rois_l.valid[b].nonzero().squeeze(1)
            ci = rois_c.valid[b].nonzero().squeeze(1)
            bl, bc = rois_l.boxes[b, li], rois_c.boxes[b, ci]
            pi, pj, _ = positive_pairs(bl, bc, self.tau)
            exclude = None
            if len(pi) and len(ci):
                # Camera proposals overlapping the positive one are the same object: not negatives.
                exclude = rotated_iou_bev(bc[pj].detach().float(), bc.detach().float()) > self.tau
            neg = knn_negatives(bc[:, :2], pj, self.k, exclude)  # (P, k) into ci
            z_c = z_c_all[b, ci]
            zl.append(z_l_all[b, li[pi]])
            zp.append(z_c[pj])
            zn.append(z_c[neg.clamp(min=0)] if len(ci) else z_c.new_zeros(len(pi), self.k, z_c.shape[-1]))
            nv.append(neg >= 0)
            from_gt.append(rois_c.from_gt[b, ci[pj]])
            if self.want_viz:
                neg_xy = torch.full((*neg.shape, 2), float("nan"), device=bc.device)
                if len(ci):
                    neg_xy = torch.where((neg >= 0)[..., None], bc[neg.clamp(min=0), :2].float(), neg_xy)
                train_viz.append((bl[pi, :2].float(), bc[pj, :2].float(), neg_xy))
        z_l, z_pos, z_neg, neg_valid = torch.cat(zl), torch.cat(zp), torch.cat(zn), torch.cat(nv)
        loss = info_nce(z_l, z_pos, z_neg, neg_valid, self.temperature, self.loss_form)
        with torch.no_grad():
            P = len(z_l)
            stats = {"align/positives": float(P)}
            if P:
                stats["align/gt_positive_share"] = float(torch.cat(from_gt).float().mean())
                a = F.normalize(z_l.float(), dim=-1)
                s_pos = (a * F.normalize(z_pos.float(), dim=-1)).sum(-1)
                s_neg = torch.einsum("pd,pkd->pk", a, F.normalize(z_neg.float(), dim=-1))
                s_neg = s_neg.masked_fill(~neg_valid, float("-inf")).max(1).values
                has = torch.isfinite(s_neg)
                if has.any():
                    stats["align/margin"] = float((s_pos[has] - s_neg[has]).mean())
        return loss, stats, train_viz

    @torch.no_grad()
    def _viz(self, props_l: Proposals, props_c: Proposals, matches, train_viz) -> list[dict]:
        """Per sample, NumPy, in the layout ``viz/rerun.py:log_instances`` and
        ``evaluation/matches.py`` read: the LiDAR proposals scoring at least
        ``viz_score_threshold``; the camera proposals that score that much *or* that one of those
        LiDAR proposals matched or considered (so no match is lost to a low camera score); each
        LiDAR proposal's ``match`` (into the camera boxes, -1 for none or the oracle),
        ``candidates`` (N, k) into them, ``candidate_xy`` (N, k [+1 with the oracle], 2) and
        ``match_slot`` (N,); in training the positive pairs and their negatives as positions."""
        out = []
        for b, (li, ci, match, sim, cand, o_xy, took) in enumerate(matches):
            keep_l = props_l.scores[b, li] >= self.viz_score_threshold
            keep_c = props_c.scores[b, ci] >= self.viz_score_threshold
            used = torch.cat([match[keep_l], cand[keep_l].reshape(-1)])
            keep_c[used[used >= 0]] = True
            # Re-index camera proposals to the kept subset (-1 stays -1).
            remap = torch.full((len(ci),), -1, dtype=torch.long, device=ci.device)
            remap[keep_c] = torch.arange(int(keep_c.sum()), device=ci.device)

            def rm(idx, remap=remap):
                return torch.where(idx >= 0, remap[idx.clamp(min=0)], idx)

            cand_k, m_k = cand[keep_l], match[keep_l]  # (n, k), (n,) into ci
            cand_xy = torch.full((*cand_k.shape, 2), float("nan"), device=ci.device)
            if len(ci):
                c_xy = props_c.boxes[b, ci, :2].float()
                cand_xy = torch.where((cand_k >= 0)[..., None], c_xy[cand_k.clamp(min=0)], cand_xy)
            # The match is always one of the candidates (retrieve picks among them).
            hit = (m_k[:, None] == cand_k) & (m_k[:, None] >= 0)
            slot = torch.where(hit.any(1), hit.float().argmax(1), torch.full_like(m_k, -1))
            if self.oracle != "none":
                cand_xy = torch.cat([cand_xy, o_xy[keep_l][:, None]], 1)
                slot = torch.where(took[keep_l], torch.full_like(slot, cand_xy.shape[1] - 1), slot)
            entry = {
                "lidar_boxes": props_l.boxes[b, li[keep_l]].cpu().numpy(),
                "camera_boxes": props_c.boxes[b, ci[keep_c]].cpu().numpy(),
                "lidar_scores": props_l.scores[b, li[keep_l]].cpu().numpy(),
                "camera_scores": props_c.scores[b, ci[keep_c]].cpu().numpy(),
                "match": rm(m_k).cpu().numpy(),
                "similarity": sim[keep_l].float().cpu().numpy(),
                "candidates": rm(cand_k).cpu().numpy(),
                "candidate_xy": cand_xy.cpu().numpy(),
                "match_slot": slot.cpu().numpy(),
            }
            if train_viz:
                anchor, positive, negative = train_viz[b]
                entry["train_lidar_xy"] = anchor.cpu().numpy()
                entry["train_positive_xy"] = positive.cpu().numpy()
                entry["train_negative_xy"] = negative.cpu().numpy()
            out.append(entry)
        return out


class InstancesOnlyFusion(_InstanceBase):
    """``fusion=instances_only`` (Table 6, middle row: C.L. without I.F.): the L-/C-Instance heads
    and their RoI features are added to the BEV, each at its own proposal's footprint, without
    contrastive alignment or retrieval; then the ConvFuser."""

    def __init__(
        self,
        camera_channels: int,
        lidar_channels: int,
        **kwargs,
    ):
        super().__init__(camera_channels, lidar_channels, **kwargs)
        self.value_lidar = nn.Linear(5 * lidar_channels, self.instance_channels)
        self.value_camera = nn.Linear(5 * camera_channels, self.instance_channels)
        self.fuser = ConvFuser(
            camera_channels + lidar_channels + 2 * self.instance_channels, self.out_channels
        )
        self.lidar_input = (int(camera_channels), int(camera_channels) + int(lidar_channels))

    def forward(self, camera_bev, lidar_bev, batch, targets=None) -> FusionOutput:
        preds_l = self.lidar_instance(lidar_bev)
        preds_c = self.camera_instance(camera_bev)
        props_l = self.lidar_instance.proposals(preds_l)
        props_c = self.camera_instance.proposals(preds_c)
        losses = self._proposal_losses(preds_l, preds_c, batch) if self.training else {}
        v_l = self.value_lidar(sample_roi_features(lidar_bev, props_l.boxes, self.grid))
        v_c = self.value_camera(sample_roi_features(camera_bev, props_c.boxes, self.grid))
        fused = self._fuse(
            [camera_bev, lidar_bev],
            [
                (v_l, props_l.boxes, props_l.scores * props_l.valid),
                (v_c, props_c.boxes, props_c.scores * props_c.valid),
            ],
        )
        return FusionOutput(bev=fused, losses=losses, viz={})
