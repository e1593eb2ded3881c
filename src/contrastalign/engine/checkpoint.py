"""Atomic, safe checkpoints.

A checkpoint is a ``torch.save``d dict of plain tensors and Python containers only:
``model``, ``optimizer``, ``scheduler``, ``scaler`` (the fp16 ``GradScaler``'s state, empty
otherwise), ``step``, ``epoch``, ``world_size``, ``rng`` (rank 0's torch/NumPy/Python/CUDA
states, as tensors and lists) and ``rng_per_rank`` (every rank's), ``hooks`` (hook states by
hook class name), ``config`` (the resolved config as a YAML string: what ``contrastalign-eval``
evaluates with), ``overrides`` (the run's command-line overrides, a record),
``format_version``. It is written to a temporary file in the same directory, fsynced, then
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

# Defined outside engine/ so that models/ (model surgery, models/init.py) can raise it too.
from contrastalign.errors import CheckpointError
from contrastalign.models.init import fit_problems

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "load_model_state",
    "rng_state",
    "set_rng_state",
    "FORMAT_VERSION",
]

FORMAT_VERSION = 1
# mkstemp creates 0600; checkpoints are shared run outputs (eval on another account, copying).
CHECKPOINT_MODE = 0o644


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


def load_model_state(model: torch.nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> None:
    """Load a state dict strictly, failing with the key diff and shape mismatches."""
    problems = fit_problems(model.state_dict(), state_dict)
    if problems:
        header = f"checkpoint {source} does not fit this model (another model variant or config?):"
        raise CheckpointError("\n".join([header, *problems]))
    model.load_state_dict(state_dict, strict=True)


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
