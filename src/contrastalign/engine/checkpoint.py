"""Atomic, safe checkpoints.

A checkpoint is a ``torch.save``d dict of plain tensors and Python containers only:
``model``, ``optimizer``, ``scheduler``, ``scaler`` (the fp16 ``GradScaler``'s state, empty
otherwise), ``step``, ``epoch``, ``world_size``, ``rng`` (rank 0's
torch/NumPy/Python/CUDA states, as tensors and lists) and ``rng_per_rank`` (every rank's),
``hooks`` (hook states by hook class name), ``config`` (the resolved config as a YAML string),
``overrides`` (the run's command-line overrides), ``format_version``. It is written to a temporary file in the same directory, fsynced, then
renamed over the target (and the directory fsynced), so a crash at any point leaves either the
old or the new file, never a partial one. Checkpoints are made world-readable (0644), like any
other run output; ``mkstemp`` alone would leave them 0600.

Loading always uses ``torch.load(weights_only=True)``: a file carrying arbitrary pickled objects
is refused rather than executed.
"""

from __future__ import annotations

import errno
import os
import pickle
import random
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "load_model_state",
    "init_model_from",
    "init_camera_from",
    "init_fuser_from_lidar",
    "CAMERA_BRANCH",
    "INIT_FUSER",
    "FUSER_CONV",
    "rng_state",
    "set_rng_state",
    "FORMAT_VERSION",
]

FORMAT_VERSION = 1
# mkstemp creates 0600; checkpoints are shared run outputs (eval on another account, copying).
CHECKPOINT_MODE = 0o644


class CheckpointError(RuntimeError):
    """A checkpoint could not be read or does not fit; the message names the file."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _remove_stale_temps(path: Path) -> None:
    """Delete temp files left by earlier writes of ``path`` that were killed before their rename."""
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            stale.unlink()
        except OSError:
            pass


def save_checkpoint(state: dict[str, Any], path: str | Path, _before_rename=None) -> Path:
    """Atomically write ``state`` to ``path`` (temp file + fsync + rename).

    A crash at any point leaves the previous file intact; temp files of earlier writes that were
    killed before their rename are removed first. A full disk raises ``OSError(ENOSPC)`` naming
    the file and the space left. ``_before_rename`` is a test hook called between the fsync and
    the rename (to simulate a crash there).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fchmod(f.fileno(), CHECKPOINT_MODE)
            os.fsync(f.fileno())
        if _before_rename is not None:
            _before_rename(Path(tmp))
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if _is_disk_full(e):
            free = shutil.disk_usage(path.parent).free / 1024**2
            raise OSError(
                errno.ENOSPC,
                f"could not write checkpoint {path}: the disk is full ({free:.0f} MiB free); "
                f"the previous checkpoint is kept; free space and resume with trainer.resume=auto",
            ) from e
        raise
    return path


def _is_disk_full(e: BaseException) -> bool:
    # torch.save reports ENOSPC as an OSError, or as a RuntimeError from its zip writer.
    if isinstance(e, OSError) and e.errno == errno.ENOSPC:
        return True
    return isinstance(e, RuntimeError) and ("unexpected pos" in str(e) or "No space left" in str(e))


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; clear errors for missing, truncated or
    unsafe files."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    truncated = "use the previous checkpoint (e.g. best.pt) or retrain"
    # torch.save writes a zip archive whose directory is at the end: a cut-off file is no
    # longer a zip, and torch.load would then try the legacy pickle format and report an
    # unpickling error, which reads like an unsafe file rather than a truncated one.
    if not zipfile.is_zipfile(path):
        size = path.stat().st_size
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupt ({size} bytes, not a complete torch.save archive); "
            + truncated
        )
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"checkpoint {path} was refused by torch.load(weights_only=True): it contains objects other than "
            f"tensors and plain containers, so it was not written by contrastalign and will not be unpickled ({e})"
        ) from e
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError) as e:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupt ({type(e).__name__}: {e}); " + truncated
        ) from e
    if not isinstance(state, dict) or "model" not in state:
        raise CheckpointError(f"checkpoint {path} is not a contrastalign checkpoint (no 'model' entry)")
    return state


def _fit_problems(own: dict[str, torch.Tensor], theirs: dict[str, torch.Tensor]) -> list[str]:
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


def load_model_state(model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> None:
    """Load a state dict strictly, failing with the key diff and shape mismatches."""
    problems = _fit_problems(model.state_dict(), state_dict)
    if problems:
        header = f"checkpoint {source} does not fit this model (another model variant or config?):"
        raise CheckpointError("\n".join([header, *problems]))
    model.load_state_dict(state_dict, strict=True)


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


# The fuser's first conv (FusionDetector.fusion.fuser = Conv2d -> BN -> ReLU).
FUSER_CONV = "fusion.fuser.0.weight"
INIT_FUSER = ("fresh", "lidar")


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
    if FUSER_CONV not in state_dict:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: {source} has no {FUSER_CONV}; it needs trainer.init_from to be a "
            "fusion=lidar_only checkpoint"
        )
    own = model.state_dict()[FUSER_CONV]
    theirs = state_dict[FUSER_CONV]
    start, stop = span
    want = (own.shape[0], stop - start, *own.shape[2:])
    if tuple(theirs.shape) != want:
        raise CheckpointError(
            f"trainer.init_fuser=lidar: {source}'s {FUSER_CONV} has shape {tuple(theirs.shape)}, but this "
            f"model's LiDAR input channels [{start}, {stop}) need {want}: trainer.init_from must be a "
            "fusion=lidar_only checkpoint with the same LiDAR encoder and fuser width"
        )
    weight = torch.zeros_like(own)
    weight[:, start:stop] = theirs.to(own.dtype)
    model.load_state_dict({FUSER_CONV: weight}, strict=False)
    return start, stop


# The modules of the camera branch (FusionDetector): what trainer.init_camera_from copies.
CAMERA_BRANCH = ("image_encoder", "view_transform")


def init_camera_from(model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> list[str]:
    """Initialise the camera branch of ``model`` (``CAMERA_BRANCH``: image encoder and view
    transform) from another model's (``trainer.init_camera_from``), e.g. a trained
    ``camera_only`` detector; every other tensor is left as it is.

    BEVFusion's fused detector starts its camera backbone from pretrained weights
    (nuImages) and the rest from the LiDAR-only detector; here the camera branch comes from a
    camera-only detector trained on the same world. Unlike ``init_model_from``, the branch
    must fit exactly: every camera tensor of the model is in the checkpoint with its shape
    (another backbone, image size or depth bins would otherwise leave part of the branch
    fresh without a word). Returns the keys loaded.
    """
    prefixes = tuple(f"{m}." for m in CAMERA_BRANCH)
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
            f"{'/'.join(CAMERA_BRANCH)} tensors; a lidar_only checkpoint?); pass one of a model with a camera, "
            "e.g. one trained with fusion=camera_only"
        )
    problems = _fit_problems(own, theirs)
    if problems:
        header = (
            f"trainer.init_camera_from={source}: its camera branch does not fit this model (another backbone, "
            "view transform, image size or depth bins?):"
        )
        raise CheckpointError("\n".join([header, *problems]))
    model.load_state_dict(theirs, strict=False)
    return sorted(theirs)


def rng_state() -> dict[str, Any]:
    """Torch, NumPy and Python RNG states as weights_only-loadable values."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what ``rng_state`` returned. The tensors may have been loaded onto a GPU
    (``map_location``); RNG states are CPU byte tensors, so they are moved back first."""
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
