"""Helpers of a run: seeding, knob checks, output checks, loader settings, threads; the
config a checkpoint is evaluated with (``checkpoint_config``) and the check that a resume fits
its checkpoint (``resume_config_diff``).

Shared by ``engine/build.py`` (training), ``contrastalign-eval`` and the Python API.
"""

from __future__ import annotations

import os
import random
import shutil
import warnings
from collections.abc import Sequence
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
    "INFERENCE_KEYS",
    "EVAL_KEYS",
    "EVAL_SECTIONS",
    "checkpoint_config",
    "resume_config_diff",
    "MODEL_SECTIONS",
    "RESUME_KEYS",
    "autocast_dtype",
    "launcher_threads",
    "loader_kwargs",
]

# Top-level knobs that only some fusions read (DESIGN.md: a knob the fusion ignores must warn).
KNOBS = ("tau", "k", "temperature")
# Config sections that shape the model, and keys that fix the optimisation trajectory: resuming
# a training run with any of them changed is refused (``resume_config_diff``). The knobs are not
# listed on their own: a part that reads one interpolates it, so its value shows up in that
# part's section. A resume restores the optimiser and the scheduler from the checkpoint, so a
# changed lr or schedule would be silently ignored, a changed max_steps would break the one-cycle
# schedule part-way, and a changed batch size or seed would change the data order.
MODEL_SECTIONS = ("backbone", "view_transform", "lidar", "fusion", "head", "grid", "image")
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
# What an evaluation of a checkpoint may override on the checkpoint's stored config
# (``checkpoint_config``): the data and the evaluation (``data.*``, ``eval.*``, the ``data=`` and
# ``noise=`` options and ``noise.*``), the model keys that act at inference only and leave the
# weights alone (ContrastAlign's retrieval threshold, the recording's score filter, the oracle),
# and where it runs, and the alignment stage (``align=``/``align.*``: it has no weights of the
# detector's and acts before it). Anything else would evaluate another model than the one trained.
EVAL_SECTIONS = ("data", "eval", "noise", "align")
EVAL_GROUPS = ("data", "noise", "align")
# A checkpoint written before the alignment stage existed ran without one.
NO_ALIGN = {"_target_": "contrastalign.models.align.stage.NoAlign"}
INFERENCE_KEYS = (
    "fusion.match_threshold",
    "fusion.viz_score_threshold",
    "fusion.oracle",
    "fusion.oracle_radius",
)
EVAL_KEYS = (*INFERENCE_KEYS, "trainer.threads", "device")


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
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    return {k: v for key, sub in d.items() for k, v in _flatten(sub, f"{prefix}{key}.").items()}


def resume_config_diff(saved_yaml: str, cfg: DictConfig) -> list[str]:
    """``"key (checkpoint value -> this value)"`` for each key under ``MODEL_SECTIONS`` or in
    ``RESUME_KEYS`` whose value differs between a checkpoint's resolved config and ``cfg``: what
    makes a resume of that checkpoint with ``cfg`` refused."""
    if not saved_yaml:
        return []
    saved = _flatten(OmegaConf.to_container(OmegaConf.create(saved_yaml), resolve=False))
    now = _flatten(OmegaConf.to_container(cfg, resolve=True))
    watched = (*MODEL_SECTIONS, *RESUME_KEYS)
    keys = {k for k in (*saved, *now) if k in watched or k.startswith(tuple(f"{w}." for w in watched))}
    return [f"{k} ({saved.get(k)!r} -> {now.get(k)!r})" for k in sorted(keys) if saved.get(k) != now.get(k)]


_ABSENT = object()


def _schema_of(section: str, node) -> DictConfig | None:
    """The schema node (a structured config) of a stored config's top-level ``section``: the
    group option whose ``_target_``, ``name`` or ``kind`` it has (``fusion``, ``data``,
    ``noise``, ...), or the top-level schema's typed field (``eval``, ``grid``, ``image``);
    None where none fits (a schema changed since training)."""
    from hydra.core.config_store import ConfigStore

    from contrastalign.config.schema import register_configs

    register_configs()
    repo = ConfigStore.instance().repo
    if not isinstance(node, DictConfig):
        return None
    options = repo.get(section)
    if isinstance(options, dict):
        ident = ("_target_", "name", "kind")

        def same(a, b) -> bool:
            return all(str(a.get(k)) == str(b.get(k)) for k in ident if k in a or k in b)

        candidates = [o.node for o in options.values() if isinstance(getattr(o, "node", None), DictConfig)]
        candidates = [c for c in candidates if same(c, node)] if len(candidates) > 1 else candidates
    else:
        top = repo["config_schema.yaml"].node
        candidates = [top[section]] if isinstance(top.get(section), DictConfig) else []
    for schema in candidates:
        try:
            return OmegaConf.merge(schema, node)
        except Exception:  # the stored section no longer fits this schema
            continue
    return None


def _validate(cfg: DictConfig, parsed, checkpoint: str) -> None:
    """Check the dotted overrides in ``parsed``, before they are merged into ``cfg``, against
    the schema of their section: an unknown key or a wrong type raises ``ConfigError`` naming
    it, and so does a value out of its range (``config/ranges.py``)."""
    from contrastalign.config.compose import ConfigError
    from contrastalign.config.ranges import check_ranges

    typed: dict = {}
    for o in parsed:
        section, _, rest = o.key_or_group.partition(".")
        if not rest or o.is_delete():
            continue
        if section not in typed:
            typed[section] = _schema_of(section, cfg.get(section))
        node = typed[section]
        if node is None:
            continue
        try:
            OmegaConf.update(node, rest, o.value(), merge=False)
        except Exception as e:  # omegaconf's ValidationError / ConfigKeyError name the key
            raise ConfigError(
                f"override {o.input_line!r} does not fit the config of {checkpoint}: {e}"
            ) from e
    check_ranges(OmegaConf.create({k: v for k, v in typed.items() if v is not None}))


def _may_override(key: str) -> bool:
    return key in EVAL_KEYS or key in EVAL_GROUPS or key.startswith(tuple(f"{s}." for s in EVAL_SECTIONS))


def checkpoint_config(state: dict, checkpoint: str, overrides: Sequence[str]) -> DictConfig:
    """The config to evaluate a loaded checkpoint with: its stored, resolved config
    (``state["config"]``), the config it was trained as, with ``overrides`` (Hydra syntax) merged
    on. Only data, evaluation and run keys may be overridden (``EVAL_SECTIONS``, ``EVAL_KEYS``);
    any other override raises ``CheckpointError`` naming it. A ``data=<option>`` or
    ``noise=<option>`` group override replaces that section by the option's, composed from the
    config files (with the section's own dotted overrides); other overrides must name a key of
    the stored config (``ConfigError`` otherwise) unless prefixed with ``+``."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from contrastalign.config.compose import ConfigError, compose_config
    from contrastalign.engine.legacy import upgrade_config
    from contrastalign.errors import CheckpointError

    saved = state.get("config") or ""
    if not saved:
        raise CheckpointError(
            f"checkpoint {checkpoint} stores no config (state['config']), so it cannot be evaluated as it was "
            "trained; evaluate a checkpoint written by contrastalign-train"
        )
    stored = OmegaConf.to_container(OmegaConf.create(saved), resolve=False)
    renamed = upgrade_config(stored)  # a checkpoint of an older version: today's names
    if renamed:
        warnings.warn(
            f"{checkpoint} was written by an older version of contrastalign; its stored config is read with "
            f"today's names: {'; '.join(renamed)}",
            UserWarning,
            stacklevel=2,
        )
    stored.setdefault("align", dict(NO_ALIGN))
    cfg = OmegaConf.create(stored)
    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception as e:  # hydra's OverrideParseException names the override
        raise ConfigError(f"invalid override ({e})") from e
    refused = [o for o in parsed if not _may_override(o.key_or_group)]
    if refused:
        changes = [
            f"{o.key_or_group} ({OmegaConf.select(cfg, o.key_or_group)!r} -> {o.value()!r})" for o in refused
        ]
        allowed = ", ".join(
            [*(f"{s}.*" for s in EVAL_SECTIONS), *(f"{g}=<option>" for g in EVAL_GROUPS), *EVAL_KEYS]
        )
        raise CheckpointError(
            f"overrides change the model that {checkpoint} was trained as: {', '.join(changes)}; "
            f"an evaluation runs the checkpoint's stored config and may override only {allowed}"
        )
    groups = [o.key_or_group for o in parsed if o.key_or_group in EVAL_GROUPS and not o.is_delete()]
    for group in groups:
        # Only this section is composed (a default config with the option), nothing else.
        lines = [o.input_line for o in parsed if o.key_or_group.split(".", 1)[0] == group]
        section = compose_config(lines)[group]
        cfg[group] = OmegaConf.to_container(section, resolve=False)
    dotted = [o for o in parsed if o.key_or_group.split(".", 1)[0] not in groups]  # groups: composed above
    for o in dotted:
        key = o.key_or_group
        if o.is_sweep_override():
            raise ConfigError(f"override {o.input_line!r}: a sweep; an evaluation takes one value per key")
        if OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT and not (o.is_add() or o.is_force_add()):
            raise ConfigError(
                f"override {o.input_line!r}: {key} is not a key of the config stored in {checkpoint}; "
                f"check its spelling (or add it with +{key}=...)"
            )
    # The stored config is untyped YAML: the overrides are checked against their sections' schemas.
    _validate(cfg, dotted, checkpoint)
    for o in dotted:
        if o.is_delete():
            parent, _, leaf = o.key_or_group.rpartition(".")
            node = OmegaConf.select(cfg, parent) if parent else cfg
            node.pop(leaf, None)
        else:
            OmegaConf.update(cfg, o.key_or_group, o.value(), merge=False, force_add=True)
    return cfg


def launcher_threads(n_jobs: int | None, cores: int | None = None) -> int:
    """Torch threads for one job of a parallel local launcher (joblib) running ``n_jobs`` jobs:
    cores // n_jobs, at least 1, so that jobs x threads fits the machine (joblib's negative
    n_jobs: cores + 1 + n_jobs). 0 (torch's default) without such a launcher (``n_jobs`` None/0)."""
    if not n_jobs:
        return 0
    cores = cores or os.cpu_count() or 1
    n = int(n_jobs) if int(n_jobs) > 0 else max(1, cores + 1 + int(n_jobs))
    return max(1, cores // n)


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
