"""Shared test fixtures.

The real nuScenes frames live outside the repository, in ``../shared/data/nuscenes-mini2``
(relative to the repository root). Tests that need them use the ``nusc_mini2`` fixture, which
skips with a clear reason when the folder is absent. Never copy those files into the repo.

Hypothesis runs derandomized by default (profile ``repeatable``): the same examples on every run,
so a CI result does not depend on the draw. ``HYPOTHESIS_PROFILE=explore make test`` draws fresh
examples (with more of them) to hunt for new counterexamples.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Under pytest-xdist (`make test` runs `-n auto`), each worker process gets an equal share of the
# cores, so that workers x intra-op threads fits the machine instead of oversubscribing it.
_XDIST_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
if _XDIST_WORKERS > 1:
    import torch

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _XDIST_WORKERS))

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=300)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

REPO_ROOT = Path(__file__).resolve().parents[1]
NUSC_MINI2 = Path(
    os.environ.get("CONTRASTALIGN_NUSC_MINI2", REPO_ROOT.parent / "shared" / "data" / "nuscenes-mini2")
)


@pytest.fixture(scope="session")
def nusc_mini2() -> Path:
    if not (NUSC_MINI2 / "v1.0-mini").is_dir():
        pytest.skip(
            f"real nuScenes frames not found at {NUSC_MINI2} "
            "(set CONTRASTALIGN_NUSC_MINI2 or place ../shared/data/nuscenes-mini2 beside the repo)"
        )
    return NUSC_MINI2


# Tests import hand-built inputs from tests/factories.py.
import sys  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
