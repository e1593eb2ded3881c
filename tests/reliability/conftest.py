"""Fixtures for the reliability tests (run helpers shared with tests/engine and tests/cli).

Every test runs torch on one thread: on a small shared machine, torch's default thread pool
competing with other processes makes a 0.1 s forward take seconds.
``tmpfs(size)`` mounts a size-limited tmpfs (a real full disk) for one test; it needs root and
skips with the reason otherwise.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def tmpfs(tmp_path):
    """``mount(size_bytes) -> Path`` of an empty tmpfs of that size, unmounted after the test."""
    mounted: list[Path] = []

    def mount(size_bytes: int) -> Path:
        if os.geteuid() != 0:
            pytest.skip("a size-limited tmpfs (a real full disk) needs root to mount")
        where = tmp_path / f"tmpfs{len(mounted)}"
        where.mkdir()
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={int(size_bytes)}", "tmpfs", str(where)],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode})")
        mounted.append(where)
        return where

    yield mount
    for where in reversed(mounted):
        with contextlib.suppress(OSError):
            subprocess.run(["umount", "-l", str(where)], check=False, capture_output=True)
