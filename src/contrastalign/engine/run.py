"""Building a run from a composed config: seeding, knob checks, output checks, the trainer.

Shared by ``contrastalign-train`` and ``contrastalign-eval`` (the CLIs stay thin).
"""

from __future__ import annotations

import os
import random
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

__all__ = [
    "KNOBS",
    "check_knobs",
    "seed_everything",
    "check_output_dir",
    "model_config_diff",
    "INFERENCE_KEYS",
    "resume_config_diff",
    "adopt_sections",
    "MODEL_SECTIONS",
    "RESUME_KEYS",
    "autocast_dtype",
    "loader_kwargs",
]

# Top-level knobs that only some fusions read (DESIGN.md: a knob the fusion ignores must warn).
KNOBS = ("tau", "k", "temperature")
# Config sections that shape the model (a checkpoint must match them). The knobs are not listed
# on their own: a part that reads one interpolates it, so its value shows up in that part's
# section, and a knob the fusion ignores (``k`` for concat) does not change the model.
MODEL_SECTIONS = ("backbone", "view_transform", "lidar", "fusion", "head", "grid", "image")
# Model keys that leave the weights alone and act at inference only: an evaluation may change
# them (ContrastAlign's retrieval threshold, the recording's score filter, the oracle).
INFERENCE_KEYS = (
    "fusion.match_threshold",
    "fusion.viz_score_threshold",
    "fusion.oracle",
    "fusion.oracle_radius",
)
# Keys that fix the optimisation trajectory. A resume restores the optimiser and the scheduler
# from the checkpoint, so a changed lr or schedule would be silently ignored, a changed
# max_steps would break the one-cycle schedule part-way, and a changed batch size or seed would
# change the data order: resuming with any of them changed is refused.
RESUME_KEYS = (
    "seed",
    "trainer.max_steps",
    "trainer.batch_size",
    "trainer.lr",
    "trainer.weight_decay",
    "trainer.pct_start",
    "trainer.div_factor",
    "trainer.final_div_factor",
)


def fusion_knobs(cfg: DictConfig) -> tuple[str, ...]:
    """The knobs the chosen fusion (and its view transform) read."""
    used = set(getattr(get_class(str(cfg.fusion._target_)), "KNOBS", ()))
    if cfg.get("view_transform") is not None and "_target_" in cfg.view_transform:
        used |= set(getattr(get_class(str(cfg.view_transform._target_)), "KNOBS", ()))
    return tuple(sorted(used))


def check_knobs(cfg: DictConfig, task_overrides: list[str]) -> list[str]:
    """Warn for each override of a knob the chosen fusion ignores; returns the warnings."""
    used = set(fusion_knobs(cfg))
    fusion_name = str(cfg.fusion._target_).rsplit(".", 1)[-1]
    msgs = []
    for o in task_overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key in KNOBS and key not in used:
            msgs.append(
                f"override '{o}' is ignored by the chosen fusion ({fusion_name} reads "
                f"{', '.join(sorted(used)) or 'none of tau, k, temperature'}); did you mean fusion=contrastalign?"
            )
    for m in msgs:
        warnings.warn(m, UserWarning, stacklevel=2)
    return msgs


def seed_everything(seed: int, rank: int = 0, deterministic: bool = False) -> None:
    """Seed Python, NumPy and torch with a per-rank offset; optionally deterministic kernels."""
    s = int(seed) + 1_000_003 * int(rank)
    random.seed(s)
    np.random.seed(s % (2**32))
    torch.manual_seed(s)
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")


def check_output_dir(path: str | Path, min_free_bytes: int = 200 * 1024**2) -> Path:
    """Fail before training if ``path`` cannot be written or its disk is nearly full."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_probe"
        with open(probe, "wb") as f:
            f.write(b"\0" * 4096)
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as e:
        raise OSError(
            f"output directory {path} is not writable ({e.strerror or e}); choose another with hydra.run.dir=..."
        ) from e
    free = shutil.disk_usage(path).free
    if free < min_free_bytes:
        raise OSError(
            f"output directory {path} has only {free / 1024**2:.0f} MiB free (need at least "
            f"{min_free_bytes / 1024**2:.0f} MiB for checkpoints and logs); free space or choose another hydra.run.dir"
        )
    return path


def _flatten(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def _section(container: dict, dotted: str) -> dict:
    node = container
    for part in dotted.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return _flatten(node, f"{dotted}.") if isinstance(node, dict) else {dotted: node}


def model_config_diff(
    saved_yaml: str, cfg: DictConfig, sections=MODEL_SECTIONS, ignore: tuple[str, ...] = ()
) -> list[str]:
    """``"key (checkpoint value -> this value)"`` for each dotted key under ``sections`` (top-level
    or dotted names), other than those in ``ignore``, whose value differs between a checkpoint's
    resolved config and ``cfg``."""
    if not saved_yaml:
        return []
    saved = OmegaConf.to_container(OmegaConf.create(saved_yaml), resolve=False)
    now = OmegaConf.to_container(cfg, resolve=True)
    diff = []
    for sec in sections:
        a, b = _section(saved, sec), _section(now, sec)
        for key in sorted(set(a) | set(b)):
            if key not in ignore and a.get(key) != b.get(key):
                diff.append(f"{key} ({a.get(key)!r} -> {b.get(key)!r})")
    return diff


def adopt_sections(cfg: DictConfig, saved_yaml: str, sections=MODEL_SECTIONS) -> DictConfig:
    """``cfg`` with its top-level ``sections`` replaced by a checkpoint's stored ones (a plain,
    unstructured config: the stored values were validated when the checkpoint was trained)."""
    saved = OmegaConf.to_container(OmegaConf.create(saved_yaml), resolve=False)
    merged = OmegaConf.to_container(cfg, resolve=False)
    for sec in sections:
        if sec in saved:
            merged[sec] = saved[sec]
    return OmegaConf.create(merged)


def resume_config_diff(saved_yaml: str, cfg: DictConfig) -> list[str]:
    """What ``model_config_diff`` reports, plus the ``RESUME_KEYS`` that differ."""
    return model_config_diff(saved_yaml, cfg, MODEL_SECTIONS + RESUME_KEYS)


def autocast_dtype(name: str) -> torch.dtype | None:
    """The autocast dtype of a resolved ``trainer.autocast`` (``engine/levers.py:resolve_autocast``
    turns ``auto`` into ``bf16`` or ``none`` first)."""
    table = {"none": None, "bf16": torch.bfloat16, "fp16": torch.float16}
    if name not in table:
        raise ValueError(f"trainer.autocast must be one of {sorted([*table, 'auto'])}, got {name!r}")
    return table[name]


def _worker_init(_worker_id: int) -> None:
    # One thread per data worker: the model's threads do the heavy lifting.
    torch.set_num_threads(1)


def loader_kwargs(batch_size: int, num_workers: int, device: torch.device) -> dict:
    from contrastalign.data.collate import collate

    kw = {
        "batch_size": int(batch_size),
        "num_workers": int(num_workers),
        "collate_fn": collate,
        "pin_memory": device.type == "cuda",
        "worker_init_fn": _worker_init,
    }
    if num_workers > 0:
        # A dead or stuck worker raises instead of hanging the run.
        kw["timeout"] = 600
        kw["prefetch_factor"] = 2
    return kw
