"""Model surgery: starting a model, or a part of it, from another model's weights.

``trainer.init_from`` (``init_model_from``: every tensor that matches by name and shape),
``trainer.init_fuser=lidar`` (``init_fuser_from_lidar``: the fuser's first conv from a LiDAR-only
one, in the input channels ``Fusion.lidar_input`` names) and ``trainer.init_camera_from``
(``init_camera_from``: the camera branch the detector names, ``FusionDetector.camera_branch``).
The state-dict keys are derived from the model, not written here: the fusion names its first
fuser conv (``Fusion.fuser_conv``). Errors are ``CheckpointError`` naming the file.
"""

from __future__ import annotations

import torch

from contrastalign.errors import CheckpointError

__all__ = [
    "INIT_FUSER",
    "camera_branch",
    "fit_problems",
    "fuser_conv_key",
    "init_camera_from",
    "init_fuser_from_lidar",
    "init_model_from",
]

# trainer.init_fuser: a fresh fuser conv, or the LiDAR-only one in its LiDAR input channels.
INIT_FUSER = ("fresh", "lidar")


def camera_branch(model: torch.nn.Module) -> tuple[str, ...]:
    """The names of ``model``'s camera-branch modules (``FusionDetector.camera_branch``: image
    encoder and view transform); empty for a model that names none."""
    return tuple(getattr(model, "camera_branch", ()))


def fuser_conv_key(model: torch.nn.Module) -> str:
    """The state-dict key of the weight of the fusion's first fuser conv (``Fusion.fuser_conv``),
    e.g. ``fusion.fuser.0.weight``. Raises ``CheckpointError`` for a fusion without one."""
    fusion = getattr(model, "fusion", None)
    conv = getattr(fusion, "fuser_conv", None)
    if conv is None:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: this model's fusion has no fuser conv ({type(fusion).__name__}); "
            "use trainer.init_fuser=fresh"
        )
    names = {id(p): name for name, p in model.named_parameters()}
    return names[id(conv.weight)]


def fit_problems(own: dict[str, torch.Tensor], theirs: dict[str, torch.Tensor]) -> list[str]:
    """Why the state dict ``theirs`` does not load strictly into ``own``: one indented line each
    for missing keys, unexpected keys and shape mismatches; empty when it fits."""
    missing = sorted(set(own) - set(theirs))
    unexpected = sorted(set(theirs) - set(own))
    shapes = sorted(
        f"{k}: checkpoint {tuple(theirs[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(own) & set(theirs)
        if tuple(own[k].shape) != tuple(theirs[k].shape)
    )

    def show(items):
        if len(items) <= 12:
            return ", ".join(items)
        # A whole branch differs (e.g. lidar_only vs concat): name the modules, then examples.
        groups: dict[str, int] = {}
        for k in items:
            top = k.split(".", 1)[0].split(":", 1)[0]
            groups[top] = groups.get(top, 0) + 1
        modules = ", ".join(f"{g}.* ({n})" for g, n in groups.items())
        return f"{modules}; e.g. {', '.join(items[:6])}, ... ({len(items)} in all)"

    return [
        f"  {name}: {show(items)}"
        for name, items in (
            ("missing keys", missing),
            ("unexpected keys", unexpected),
            ("shape mismatches", shapes),
        )
        if items
    ]


def init_model_from(
    model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str
) -> dict[str, list[str]]:
    """Initialise ``model`` from another model's weights (``trainer.init_from``).

    BEVFusion's recipe: the fused detector starts from a LiDAR-only checkpoint
    (mmcv ``load_from``, non-strict). Every tensor whose name and shape match is copied;
    tensors the checkpoint lacks (the camera branch) and tensors whose shape differs (the
    fuser's first conv, whose input gains the camera channels) keep their fresh
    initialisation. Nothing matching at all is an error: the file is then from an unrelated
    model. Returns ``{"loaded", "shape_mismatch", "new", "unused"}`` key lists.
    """
    own = model.state_dict()
    loaded = sorted(k for k in own if k in state_dict and tuple(own[k].shape) == tuple(state_dict[k].shape))
    mismatch = sorted(
        f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in own
        if k in state_dict and tuple(own[k].shape) != tuple(state_dict[k].shape)
    )
    new = sorted(k for k in own if k not in state_dict)
    unused = sorted(k for k in state_dict if k not in own)
    if not loaded:
        raise CheckpointError(
            f"trainer.init_from={source}: no tensor of the checkpoint matches this model by name and shape "
            f"({len(unused)} unused, {len(mismatch)} shape mismatches); it is from an unrelated model"
        )
    model.load_state_dict({k: state_dict[k] for k in loaded}, strict=False)
    return {"loaded": loaded, "shape_mismatch": mismatch, "new": new, "unused": unused}


def init_fuser_from_lidar(
    model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str
) -> tuple[int, int]:
    """``trainer.init_fuser=lidar``: start the fuser's first conv so that the fused model
    computes, before its first step, what the LiDAR-only model of ``state_dict`` computes.

    ``init_model_from`` copies every tensor that matches by name and shape, but the fuser's
    first conv gains the camera (and instance) input channels, so it keeps a fresh init (mmcv's
    non-strict ``load_from``, BEVFusion's recipe) and the decoder and head it feeds, which were
    loaded, first see a random mix of their old input. Here the LiDAR-only conv, (out, C_lidar,
    3, 3), fills the fused conv's LiDAR input channels (``model.fusion.lidar_input``) and every
    other input channel is zero. The conv has no bias and the BN after it is loaded, so the
    fused BEV equals the LiDAR-only one at step 0. The zero weights still receive gradients
    (the input times the upstream gradient), so the camera path grows from step 1, as a
    zero-initialised branch does. Call it after ``init_model_from``. Returns the channel range.
    """
    fusion = getattr(model, "fusion", None)
    span = getattr(fusion, "lidar_input", None)
    if span is None:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: this model's fusion has no LiDAR input ({type(fusion).__name__}); "
            "use trainer.init_fuser=fresh"
        )
    key = fuser_conv_key(model)
    if key not in state_dict:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: {source} has no {key}; it needs trainer.init_from to be a "
            "fusion=lidar_only checkpoint"
        )
    own = model.state_dict()[key]
    theirs = state_dict[key]
    start, stop = span
    want = (own.shape[0], stop - start, *own.shape[2:])
    if tuple(theirs.shape) != want:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: {source}'s {key} has shape {tuple(theirs.shape)}, but this "
            f"model's LiDAR input channels [{start}, {stop}) need {want}: trainer.init_from must be a "
            "fusion=lidar_only checkpoint with the same LiDAR encoder and fuser width"
        )
    weight = torch.zeros_like(own)
    weight[:, start:stop] = theirs.to(own.dtype)
    model.load_state_dict({key: weight}, strict=False)
    return start, stop


def init_camera_from(model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> list[str]:
    """Initialise the camera branch of ``model`` (``camera_branch(model)``: the detector's image
    encoder and view transform) from another model's (``trainer.init_camera_from``), e.g. a trained
    ``camera_only`` detector; every other tensor is left as it is.

    BEVFusion's fused detector starts its camera backbone from pretrained weights
    (nuImages) and the rest from the LiDAR-only detector; here the camera branch comes from a
    camera-only detector trained on the same world. Unlike ``init_model_from``, the branch
    must fit exactly: every camera tensor of the model is in the checkpoint with its shape
    (another backbone, image size or depth bins would otherwise leave part of the branch
    fresh without a word). Returns the keys loaded.
    """
    branch = camera_branch(model)
    prefixes = tuple(f"{m}." for m in branch)
    own = {k: v for k, v in model.state_dict().items() if k.startswith(prefixes)}
    if not own:
        raise CheckpointError(
            f"trainer.init_camera_from={source}: this model has no camera branch (its fusion does not use "
            "the camera, e.g. fusion=lidar_only); drop trainer.init_camera_from"
        )
    theirs = {k: v for k, v in state_dict.items() if k.startswith(prefixes)}
    if not theirs:
        raise CheckpointError(
            f"trainer.init_camera_from={source}: the checkpoint has no camera branch (no "
            f"{'/'.join(branch)} tensors; a lidar_only checkpoint?); pass one of a model with a camera, "
            "e.g. one trained with fusion=camera_only"
        )
    problems = fit_problems(own, theirs)
    if problems:
        header = (
            f"trainer.init_camera_from={source}: its camera branch does not fit this model (another backbone, "
            "view transform, image size or depth bins?):"
        )
        raise CheckpointError("\n".join([header, *problems]))
    model.load_state_dict(theirs, strict=False)
    return sorted(theirs)
