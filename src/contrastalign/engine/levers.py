"""Speed levers of a run (``docs/performance.md``, "Speed levers"): memory format, compilation and
precision, each a flag of ``trainer``.

- ``trainer.channels_last``: the model's 2-D convolution stacks (``DENSE_STACKS``) take their
  4-D inputs in NHWC (``torch.channels_last``), and their weights are stored that way, so that
  oneDNN (CPU) and cuDNN (GPU) run the convolutions without reordering each input.
- ``trainer.compile``: ``torch.compile`` (inductor) of the same stacks, in place
  (``nn.Module.compile``: the state-dict keys do not change, so checkpoints stay loadable by an
  eager model). Only these static-shape parts are compiled: the parts whose sizes vary from
  sample to sample (voxelisation, the pillar net, proposals, RoI sampling, assignment) stay
  eager, so nothing recompiles per step; a new shape (the evaluation's last, smaller batch) or
  the switch to eval mode compiles once more. Inductor's on-disk cache (``TORCHINDUCTOR_CACHE_DIR``,
  here ``.cache/inductor`` unless set) reuses the compiled kernels in later runs.
- ``trainer.autocast=auto``: bf16 autocast where the hardware computes bf16 natively (a CUDA
  device that supports it; a CPU with AVX-512 BF16 or AMX), fp32 elsewhere; ``resolve_autocast``
  says which, and the run records it in ``metrics.json`` (``run.autocast``).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

__all__ = [
    "DENSE_STACKS",
    "dense_stacks",
    "apply_channels_last",
    "apply_compile",
    "native_bf16",
    "resolve_autocast",
]

# The model's dense, static-shape 2-D convolution stacks, by submodule name (those a model has).
DENSE_STACKS = (
    "image_encoder",
    "view_transform.dtransform",
    "view_transform.depthnet",
    "view_transform.bev_out",
    "lidar_encoder.backbone",
    "lidar_encoder.neck",
    "fusion.fuser",
    "head.decoder",
)


def dense_stacks(model: nn.Module) -> dict[str, nn.Module]:
    """The ``DENSE_STACKS`` this model has (a fusion without a camera has no image encoder)."""
    out = {}
    for name in DENSE_STACKS:
        try:
            mod = model.get_submodule(name)
        except AttributeError:
            continue
        if mod is not None and any(True for _ in mod.parameters()):
            out[name] = mod
    return out


def _to_channels_last(_module, args):
    return tuple(
        a.contiguous(memory_format=torch.channels_last) if torch.is_tensor(a) and a.ndim == 4 else a
        for a in args
    )


def apply_channels_last(model: nn.Module) -> list[str]:
    """Store the dense stacks' 4-D weights in channels_last and convert their 4-D inputs on the
    way in (their outputs stay channels_last; every later op accepts any layout). Returns the
    stacks' names. The model computes the same function (to float rounding)."""
    stacks = dense_stacks(model)
    for mod in stacks.values():
        mod.to(memory_format=torch.channels_last)
        mod.register_forward_pre_hook(_to_channels_last)
    return list(stacks)


def apply_compile(model: nn.Module, cache_dir: str | Path | None = None) -> list[str]:
    """``nn.Module.compile()`` each dense stack in place (inductor); returns the stacks' names.

    ``cache_dir`` (default: ``$TORCHINDUCTOR_CACHE_DIR`` or ``.cache/inductor``) holds inductor's
    compiled kernels across runs."""
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(Path(cache_dir or ".cache/inductor").absolute()))
    stacks = dense_stacks(model)
    for mod in stacks.values():
        mod.compile()
    return list(stacks)


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 natively (CUDA with bf16; CPU with AVX-512 BF16 or AMX)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    return False


def resolve_autocast(name: str, device: torch.device) -> str:
    """``trainer.autocast`` as run: ``auto`` becomes ``bf16`` where ``native_bf16(device)``, else
    ``none``; every other value is kept."""
    name = str(name)
    if name == "auto":
        return "bf16" if native_bf16(device) else "none"
    return name
