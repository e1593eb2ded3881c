"""The choice fields of the structured configs, as ``Enum`` types.

A wrong value then fails at composition, naming the key and listing the allowed values, as a
wrong key does (``trainer.autocast=fp8``: "Invalid value 'fp8', expected one of [none, bf16,
fp16, auto]"). Each is a ``StrEnum`` whose members' names are their values, so code that compares a
value with a string, looks it up in a dict or formats it keeps working, and a stored config
holds the plain strings. ``tests/config/test_choices.py`` checks every enum against the tuple of
names that the code which reads it accepts.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = [
    "Choice",
    "Autocast",
    "InitFuser",
    "Arch",
    "BevPool",
    "KnnBackend",
    "LossForm",
    "InstanceConv",
    "RadiusRule",
    "NoiseKind",
    "SpatialPreset",
    "RotationMode",
    "Modality",
    "Oracle",
    "MisalignMode",
    "AlignShare",
]


class Choice(StrEnum):
    """A config choice: equal to (and hashed as) its string value, shown as that string."""

    def __repr__(self) -> str:
        return repr(self.value)


class Autocast(Choice):
    """``trainer.autocast``: fp32, autocast to bf16 / fp16 (fp16 with a GradScaler), or ``auto``
    (bf16 where the hardware has it natively, else fp32; engine/levers.py)."""

    none = "none"
    bf16 = "bf16"
    fp16 = "fp16"
    auto = "auto"


class InitFuser(Choice):
    """``trainer.init_fuser`` (models/init.py ``INIT_FUSER``)."""

    fresh = "fresh"
    lidar = "lidar"


class Arch(Choice):
    """``backbone.arch`` (models/camera/backbones.py ``BACKBONES``)."""

    tiny = "tiny"
    resnet18 = "resnet18"
    resnet50 = "resnet50"
    swin_t = "swin_t"


class BevPool(Choice):
    """``view_transform.bev_pool`` (models/camera/lss.py ``BEV_POOL_CHOICES``)."""

    fast = "fast"
    fused = "fused"
    naive = "naive"
    sort_interval = "sort_interval"


class KnnBackend(Choice):
    """``view_transform.knn_backend`` of graph_lss (graph_depth.py ``KNN_BACKENDS``)."""

    auto = "auto"
    kdtree = "kdtree"
    brute = "brute"


class LossForm(Choice):
    """``fusion.loss_form`` of contrastalign: InfoNCE, or Eq. 10 as printed."""

    infonce = "infonce"
    eq10 = "eq10"


class InstanceConv(Choice):
    """``fusion.instance_conv`` (fusion/contrastalign.py ``INSTANCE_CONV``)."""

    sparse = "sparse"
    dense = "dense"


class RadiusRule(Choice):
    """``head.radius_rule`` (heads/targets.py ``RADIUS_RULES``)."""

    centerpoint = "centerpoint"
    exact = "exact"


class NoiseKind(Choice):
    """``noise.kind`` (data/misalign.py ``KINDS``)."""

    clean = "clean"
    spatial = "spatial"
    temporal = "temporal"


class SpatialPreset(Choice):
    """``noise.preset`` (data/misalign.py ``SPATIAL_PRESETS``)."""

    dong2023 = "dong2023"
    graphbev_code = "graphbev_code"
    continuous = "continuous"


class RotationMode(Choice):
    """``noise.rotation_mode``: additive noise on the rotation entries, or a rotation vector."""

    entries = "entries"
    rigid = "rigid"


class Modality(Choice):
    """``noise.modality``: which sensor lags."""

    camera = "camera"
    lidar = "lidar"


class Oracle(Choice):
    """``fusion.oracle`` of the instance fusions, evaluation only (fusion/contrastalign.py ``ORACLE``)."""

    none = "none"
    candidate = "candidate"
    match = "match"


class MisalignMode(Choice):
    """``data.augment.misalign_mode``: training-time misalignment as a rigid error of a uniform
    magnitude, or as graphbev_code's noise scaled per sample."""

    rigid = "rigid"
    graphbev_code = "graphbev_code"


class AlignShare(Choice):
    """``align.share`` (models/align/edges.py): one correction for all cameras, one per camera,
    or ``auto`` (shared, then per camera unless the told calibration proves a shared error)."""

    auto = "auto"
    shared = "shared"
    per_camera = "per_camera"
