"""The resolvers ``conf/config.yaml`` uses for Hydra's output directories.

``${ca_run_id:}``: ``<date>/<time>``, or under torchrun ``torchrun/<elastic run id>`` so that all
ranks agree on one directory. ``${ca_output_subdir:}``: ``.hydra`` on rank 0, none elsewhere
(only rank 0 writes Hydra's files).
"""

from __future__ import annotations

import os
from datetime import datetime

from omegaconf import OmegaConf

__all__ = ["register_resolvers"]


def _run_id() -> str:
    rid = os.environ.get("TORCHELASTIC_RUN_ID")
    if rid and os.environ.get("WORLD_SIZE", "1") != "1":
        return f"torchrun/{rid}"
    return datetime.now().strftime("%Y-%m-%d/%H-%M-%S")


def _output_subdir() -> str | None:
    return ".hydra" if os.environ.get("RANK", "0") == "0" else None


def register_resolvers() -> None:
    """Register both resolvers (idempotent)."""
    if not OmegaConf.has_resolver("ca_run_id"):
        OmegaConf.register_new_resolver("ca_run_id", _run_id, use_cache=True)
        OmegaConf.register_new_resolver("ca_output_subdir", _output_subdir)
