"""A writable copy of a raw nuScenes tree for tests that damage it: copies of the JSON tables,
symlinks to the sensor files under ``samples/``."""

from __future__ import annotations

import os
from pathlib import Path


def copy_nuscenes(src: Path, dst: Path, version: str = "v1.0-mini") -> Path:
    """Copy ``src/<version>/*.json`` into ``dst`` and symlink ``src/samples/**``; returns ``dst``."""
    (dst / version).mkdir(parents=True)
    for table in (src / version).glob("*.json"):
        (dst / version / table.name).write_text(table.read_text())
    for f in (src / "samples").rglob("*"):
        if f.is_file():
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(f, target)
    return dst
