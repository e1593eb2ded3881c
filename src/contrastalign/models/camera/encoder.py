"""The camera image encoder (the ``backbone/`` config group): normalisation, backbone, FPN neck.

forward: (N, 3, H, W) images in [0, 1] (``Batch.images`` reshaped to N = B * 6) ->
(N, out_channels, ceil(H / stride), ceil(W / stride)). Images are normalised with the ImageNet
mean/std inside the module, so pretrained weights see what they were trained on.

``pretrained=PATH`` loads a local state dict of the backbone trunk (the ``backbone``
submodule, not the neck) with ``torch.load(PATH, weights_only=True)``. A checkpoint holding the
weights under a ``state_dict`` or ``model`` key is unwrapped. For Swin-T, torchvision's
``swin_t`` names load as they are and mmdetection's (BEVFusion's nuImages backbone, also inside
a detector checkpoint) are converted (``models/camera/backbone_weights.py``); keys the trunk does not
use are named in a warning. Shape mismatches always fail; missing and unexpected keys fail
unless ``strict=False``, which warns and lists them.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

from contrastalign.config.choices import Arch
from contrastalign.models.camera.backbone_weights import adapt_pretrained
from contrastalign.models.camera.backbones import build_backbone
from contrastalign.models.camera.neck import GeneralizedLSSFPN

__all__ = ["ImageEncoder", "PretrainedWeightsError", "load_pretrained"]

# ImageNet statistics of RGB images in [0, 1] (the normalisation every ImageNet backbone expects).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PretrainedWeightsError(ValueError):
    """A pretrained state dict does not fit the module; the message lists the keys."""


def _listing(title: str, items: list[str], limit: int = 20) -> str:
    shown = items[:limit]
    more = f"\n    ... and {len(items) - limit} more" if len(items) > limit else ""
    return f"  {title} ({len(items)}):\n" + "".join(f"    {s}\n" for s in shown) + more


def load_pretrained(
    module: nn.Module, path: str | Path, strict: bool = True, what: str = "backbone.pretrained"
) -> None:
    """Load the state dict at ``path`` into ``module`` (see the module docstring for the rules)."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(
            f"{what}: no file at {str(p)!r}; give the path of a local state dict (.pth / .pt)"
        )
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling errors come in several types
        raise PretrainedWeightsError(
            f"{what}: could not read {str(p)!r} as a weights-only state dict: {e}"
        ) from e
    for wrapper in ("state_dict", "model"):
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PretrainedWeightsError(f"{what}: {str(p)!r} does not hold a state dict of tensors")
    # Published naming (mmdetection's Swin) -> this library's; unused keys are named below.
    state, leftovers, may_be_missing, fmt = adapt_pretrained(module, state)
    own = module.state_dict()
    kept_init = sorted(may_be_missing - set(state))
    missing = sorted(set(own) - set(state) - may_be_missing)
    unexpected = sorted(set(state) - set(own))
    mismatched = sorted(
        f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(own) & set(state)
        if state[k].shape != own[k].shape
    )
    problems = ""
    if mismatched:
        problems += _listing("shape mismatches", mismatched)
    if strict and missing:
        problems += _listing("missing keys (in the model, not in the file)", missing)
    if strict and unexpected:
        problems += _listing("unexpected keys (in the file, not in the model)", unexpected)
    if problems:
        hint = "" if mismatched or not strict else " (set backbone.strict=false to load a partial state dict)"
        raise PretrainedWeightsError(
            f"{what}: {str(p)!r} does not fit {type(module).__name__}{hint}:\n{problems.rstrip()}"
        )
    if missing or unexpected:
        warnings.warn(
            f"{what}: loading {str(p)!r} with strict=false:\n"
            + (_listing("missing keys (left as initialised)", missing) if missing else "")
            + (_listing("unexpected keys (ignored)", unexpected) if unexpected else ""),
            stacklevel=2,
        )
    if leftovers or kept_init:
        warnings.warn(
            f"{what}: loaded {str(p)!r} ({fmt} names):\n"
            + (_listing("not used (in the file, not in the model)", leftovers) if leftovers else "")
            + (_listing(f"kept at their initialisation ({fmt} has none)", kept_init) if kept_init else ""),
            stacklevel=2,
        )
    module.load_state_dict({k: v for k, v in state.items() if k in own}, strict=False)


class ImageEncoder(nn.Module):
    """Backbone trunk + ``GeneralizedLSSFPN`` to one feature map at ``stride``.

    Args:
        arch: ``tiny``, ``resnet18``, ``resnet50`` or ``swin_t``.
        out_channels: neck output channels (BEVFusion: 256).
        stride: output stride; must be one of the backbone's level strides (BEVFusion: 8).
            The neck fuses every level at this stride or coarser.
        pretrained: path of a local state dict for the trunk, or None.
        strict: refuse missing/unexpected keys in ``pretrained`` (shape mismatches always fail).
        **backbone_kwargs: the chosen backbone's own options (e.g. Swin's ``depths``).

    Attributes: ``out_channels``, ``stride``, ``backbone`` (the trunk), ``neck``.
    """

    def __init__(
        self,
        arch: Arch,
        out_channels: int = 256,
        stride: int = 8,
        pretrained: str | None = None,
        strict: bool = True,
        **backbone_kwargs,
    ) -> None:
        super().__init__()
        self.backbone = build_backbone(arch, **backbone_kwargs)
        strides = list(self.backbone.strides)
        if int(stride) not in strides:
            raise ValueError(f"backbone.stride={stride} is not a level of {arch} (its strides are {strides})")
        self.arch = arch
        self.stride = int(stride)
        self.out_channels = int(out_channels)
        self.levels = [i for i, s in enumerate(strides) if s >= self.stride]
        if hasattr(self.backbone, "select_outputs"):
            self.backbone.select_outputs(self.levels)
        self.neck = GeneralizedLSSFPN([self.backbone.out_channels[i] for i in self.levels], self.out_channels)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        if pretrained:
            load_pretrained(self.backbone, pretrained, strict=strict)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"ImageEncoder expects (N, 3, H, W) RGB images in [0, 1], got {tuple(x.shape)}")
        x = (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
        feats = self.backbone(x)
        return self.neck([feats[i] for i in self.levels])
