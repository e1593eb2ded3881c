"""``FusionDetector``: camera branch + LiDAR branch -> fusion -> head.

Data flow (shapes for B samples, 6 cameras):
    batch -> alignment stage (``align=none|edges``, models/align/): cam2lidar (B, 6, 4, 4) as
             estimated from the frame's own LiDAR and images replaces the told one
    images (B, 6, 3, H, W) -> image encoder -> (B, 6, C_img, H/s, W/s) -> view transform -> camera BEV (B, C_cam, Hb, Wb)
    points (B, N, 5)       -> LiDAR encoder                                          -> LiDAR BEV  (B, C_lid, Hb, Wb)
    fusion(camera BEV, LiDAR BEV, batch) -> fused BEV (B, C_f, Hb, Wb) -> head (decoder + TransFusion/CenterPoint)

Training returns a dict of named, weighted losses (the trainer sums them); the fusion's scalar
diagnostics of that forward are left in ``last_stats``, and, when ``capture_train_viz`` is set,
the same ``aux`` as in evaluation in ``last_train_aux`` (the trainer's visualisation hook reads
both). Evaluation returns ``(detections, aux)``: one ``Detections`` per sample in the LiDAR frame,
and ``aux`` with the BEV maps (``camera``, ``lidar``, ``fused``, ``heatmap``; (B, C, Hb, Wb)
tensors), the fusion's ``viz`` and the alignment stage's ``align`` (``AlignOutput`` or None). A
branch the fusion does not use is neither built nor run.
"""

from __future__ import annotations

import torch
from hydra.utils import instantiate
from torch import nn

from contrastalign.data.collate import Batch
from contrastalign.models.align import NoAlign, build_aligner
from contrastalign.models.types import Detections

__all__ = ["FusionDetector", "build_detector"]


class FusionDetector(nn.Module):
    # The modules of the camera branch (what ``trainer.init_camera_from`` copies, models/init.py).
    camera_branch = ("image_encoder", "view_transform")

    def __init__(self, image_encoder, view_transform, lidar_encoder, fusion, head, align=None):
        super().__init__()
        # First in the forward: every part below reads the calibration it hands on.
        self.align = align if align is not None else NoAlign()
        self.image_encoder = image_encoder
        self.view_transform = view_transform
        self.lidar_encoder = lidar_encoder
        self.fusion = fusion
        self.head = head
        self.last_stats: dict[str, float] = {}
        self.capture_train_viz = False
        self.last_train_aux: dict | None = None

    def camera_bev(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        B, N = batch.images.shape[:2]
        feats = self.image_encoder(batch.images.flatten(0, 1))
        feats = feats.view(B, N, *feats.shape[1:])
        # A zero-filled (missing) camera contributes no features.
        feats = feats * batch.image_valid.to(feats.dtype)[:, :, None, None, None]
        out = self.view_transform(feats, batch)
        return out.bev, out.losses

    def forward(self, batch: Batch):
        losses: dict[str, torch.Tensor] = {}
        batch, aligned = self.align(batch)
        cam_bev = lidar_bev = None
        if self.fusion.needs_camera:
            cam_bev, vt_losses = self.camera_bev(batch)
            losses.update(vt_losses)
        if self.fusion.needs_lidar:
            lidar_bev = self.lidar_encoder(batch)
        # Instance fusions build their per-sample viz data only when someone will read it.
        self.fusion.want_viz = not self.training or self.capture_train_viz
        fused = self.fusion(cam_bev, lidar_bev, batch)
        preds = self.head(fused.bev)
        aux = {"fused": fused.bev, "heatmap": preds.get("heatmap"), "viz": fused.viz, "align": aligned}
        if cam_bev is not None:
            aux["camera"] = cam_bev
        if lidar_bev is not None:
            aux["lidar"] = lidar_bev
        if self.training:
            self.last_stats = dict(fused.stats)
            self.last_train_aux = (
                {k: (v.detach() if torch.is_tensor(v) else v) for k, v in aux.items()}
                if (self.capture_train_viz)
                else None
            )
            losses.update(fused.losses)
            losses.update(self.head.loss(preds, batch))
            return losses
        detections: list[Detections] = self.head.decode(preds)
        return detections, aux


def build_detector(cfg) -> FusionDetector:
    """Instantiate the parts named by ``cfg.backbone``, ``cfg.view_transform``, ``cfg.lidar``,
    ``cfg.fusion`` and ``cfg.head``, passing each the channel count of the part before it, and
    the alignment stage of ``cfg.align`` (none when the config has no ``align``)."""
    fusion_cls = _target_class(cfg.fusion)
    image_encoder = view_transform = lidar_encoder = None
    cam_ch = lidar_ch = 0
    if fusion_cls.needs_camera:
        image_encoder = instantiate(cfg.backbone)
        view_transform = instantiate(cfg.view_transform, in_channels=image_encoder.out_channels)
        cam_ch = view_transform.out_channels
    if fusion_cls.needs_lidar:
        lidar_encoder = instantiate(cfg.lidar)
        lidar_ch = lidar_encoder.out_channels
    fusion = instantiate(cfg.fusion, camera_channels=cam_ch, lidar_channels=lidar_ch)
    head = instantiate(cfg.head, in_channels=fusion.out_channels)
    align = build_aligner(cfg.get("align")) if fusion_cls.needs_camera else NoAlign()
    return FusionDetector(image_encoder, view_transform, lidar_encoder, fusion, head, align)


def _target_class(node):
    from hydra.utils import get_class

    return get_class(str(node._target_))
