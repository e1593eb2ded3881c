"""Published backbone weights, renamed to this library's modules (``backbone.pretrained``).

Swin-T is named as torchvision's ``swin_t`` (``models/camera/backbones.py``), so a torchvision
state dict needs no renaming: only its classifier (``head.*``) is left over, and the output
LayerNorms of the levels before the last (``norm0 .. norm2``), which torchvision has not, keep
their initialisation. mmdetection names Swin differently, and BEVFusion's nuImages-pretrained
camera backbone is an mmdetection Swin-T (inside a detector checkpoint: ``backbone.*`` keys next
to ``neck.*`` and the heads'). ``swin_from_mmdet`` maps it:

==========================================  ==========================================
mmdetection (``mmdet/models/backbones/swin.py``)  this library (torchvision's names)
==========================================  ==========================================
``patch_embed.projection.*``                ``features.0.0.*``
``patch_embed.norm.*``                      ``features.0.2.*``
``stages.i.blocks.j.norm1/norm2.*``         ``features.(2i+1).j.norm1/norm2.*``
``stages.i.blocks.j.attn.w_msa.qkv/proj.*`` ``features.(2i+1).j.attn.qkv/proj.*``
``...attn.w_msa.relative_position_*``      ``...attn.relative_position_*`` (the index flattened)
``stages.i.blocks.j.ffn.layers.0.0.*``      ``features.(2i+1).j.mlp.0.*``
``stages.i.blocks.j.ffn.layers.1.*``        ``features.(2i+1).j.mlp.3.*``
``stages.i.downsample.reduction/norm.*``    ``features.(2i+2).reduction/norm.*`` (reordered)
``norm{i}.*`` (the output LayerNorms)       ``norm{i}.*``, the last level's ``norm.*``
==========================================  ==========================================

The patch merging concatenates a 2x2 neighbourhood in another channel order: mmdetection's
``nn.Unfold`` gives channel ``c * 4 + (2 * dy + dx)``, this library (and torchvision, and the
original Swin) ``k * C + c`` for the offsets ``(dy, dx)`` = (0, 0), (1, 0), (0, 1), (1, 1). The
reduction's input columns and the norm's weights are permuted to match (``tests/models/
test_backbone_weights.py`` checks the merged output against ``nn.Unfold`` itself).
"""

from __future__ import annotations

import re

import torch
from torch import nn

__all__ = ["PretrainedFormat", "detect_format", "swin_from_mmdet", "adapt_pretrained"]

# Offsets (dy, dx) of this library's concatenation order, and their index in nn.Unfold's.
_MERGE_OFFSETS = ((0, 0), (1, 0), (0, 1), (1, 1))
_UNFOLD_INDEX = [2 * dy + dx for dy, dx in _MERGE_OFFSETS]


class PretrainedFormat:
    TORCHVISION = "torchvision"  # also this library's own Swin state dicts
    MMDET = "mmdetection"


def _strip_prefixes(state: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """A detector checkpoint's backbone (``backbone.*``, as mmdetection's ``init_weights``
    selects it) with DDP's ``module.`` removed; returns it and the keys left out."""
    if any(k.startswith("module.") for k in state):
        state = {k.removeprefix("module."): v for k, v in state.items()}
    if any(k.startswith("backbone.") for k in state):
        left = sorted(k for k in state if not k.startswith("backbone."))
        return {k.removeprefix("backbone."): v for k, v in state.items() if k.startswith("backbone.")}, left
    return dict(state), []


def detect_format(state: dict[str, torch.Tensor]) -> str:
    """mmdetection's Swin naming (``stages.*``, ``patch_embed.projection``) or torchvision's."""
    keys = _strip_prefixes(state)[0]
    if any(k.startswith(("stages.", "patch_embed.")) for k in keys):
        return PretrainedFormat.MMDET
    return PretrainedFormat.TORCHVISION


def _merge_weight(w: torch.Tensor) -> torch.Tensor:
    """mmdetection's (out, 4C) reduction weight -> this library's column order."""
    out, in4 = w.shape
    return w.reshape(out, in4 // 4, 4)[:, :, _UNFOLD_INDEX].permute(0, 2, 1).reshape(out, in4)


def _merge_norm(v: torch.Tensor) -> torch.Tensor:
    """mmdetection's (4C,) merge-norm weight or bias -> this library's order."""
    return v.reshape(-1, 4)[:, _UNFOLD_INDEX].t().reshape(-1)


_BLOCK = re.compile(r"stages\.(\d+)\.blocks\.(\d+)\.(.+)")
_DOWN = re.compile(r"stages\.(\d+)\.downsample\.(reduction|norm)\.(weight|bias)")
_NORM = re.compile(r"norm(\d+)\.(weight|bias)")
_BLOCK_PARTS = {
    "attn.w_msa.": "attn.",
    "ffn.layers.0.0.": "mlp.0.",
    "ffn.layers.1.": "mlp.3.",
}


def swin_from_mmdet(
    state: dict[str, torch.Tensor], num_stages: int = 4
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """An mmdetection Swin state dict (or a detector checkpoint holding one under ``backbone.``)
    in this library's names, and the keys it does not use (sorted), e.g. ``neck.*``,
    ``absolute_pos_embed``."""
    state, leftovers = _strip_prefixes(state)
    out: dict[str, torch.Tensor] = {}
    for key, v in state.items():
        if key.startswith("patch_embed.projection."):
            out["features.0.0." + key.removeprefix("patch_embed.projection.")] = v
        elif key.startswith("patch_embed.norm."):
            out["features.0.2." + key.removeprefix("patch_embed.norm.")] = v
        elif m := _BLOCK.fullmatch(key):
            i, j, rest = int(m[1]), int(m[2]), m[3]
            for theirs, ours in _BLOCK_PARTS.items():
                if rest.startswith(theirs):
                    rest = ours + rest.removeprefix(theirs)
                    break
            else:
                if not rest.startswith(("norm1.", "norm2.")):
                    leftovers.append(key)
                    continue
            if rest.endswith("relative_position_index"):
                v = v.reshape(-1)  # mmdetection keeps it (w², w²)
            out[f"features.{2 * i + 1}.{j}.{rest}"] = v
        elif m := _DOWN.fullmatch(key):
            i, part, kind = int(m[1]), m[2], m[3]
            out[f"features.{2 * i + 2}.{part}.{kind}"] = (
                _merge_weight(v) if part == "reduction" else _merge_norm(v)
            )
        elif (m := _NORM.fullmatch(key)) and int(m[1]) < num_stages:
            level = int(m[1])
            out[f"norm.{m[2]}" if level == num_stages - 1 else f"norm{level}.{m[2]}"] = v
        else:
            leftovers.append(key)
    return out, sorted(leftovers)


def adapt_pretrained(
    module: nn.Module, state: dict[str, torch.Tensor]
) -> tuple[dict, list[str], set[str], str]:
    """``(state, leftovers, may_be_missing, format)`` for loading ``state`` into ``module``.

    For a Swin trunk (``SwinTransformer``): mmdetection's names are converted; a torchvision
    file's classifier (``head.*``) and every other unused key are ``leftovers``, named in the
    loader's warning; the output LayerNorms torchvision has not (``norm0 .. norm2``) may be
    missing and keep their initialisation. Other trunks: ``state`` as it is.
    """
    from contrastalign.models.camera.backbones import SwinTransformer

    if not isinstance(module, SwinTransformer):
        return state, [], set(), PretrainedFormat.TORCHVISION
    fmt = detect_format(state)
    own = module.state_dict()
    if fmt == PretrainedFormat.MMDET:
        state, leftovers = swin_from_mmdet(state, module.num_stages)
    else:
        state, leftovers = _strip_prefixes(state)
        leftovers += [k for k in state if k not in own]
        state = {k: v for k, v in state.items() if k in own}
    may_be_missing = set()
    if fmt == PretrainedFormat.TORCHVISION:
        prefixes = tuple(f"norm{i}." for i in range(module.num_stages - 1))
        may_be_missing = {k for k in own if k.startswith(prefixes)}
    return state, sorted(leftovers), may_be_missing, fmt
