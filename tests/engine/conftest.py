"""Fixtures for the engine tests (helpers in ca_run_helpers.py, shared with tests/cli)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ca_run_helpers import trained_run  # noqa: E402


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """(run_dir, CompletedProcess) of one finished tiny training run with both loggers."""
    return trained_run(tmp_path_factory.getbasetemp() / "ca_trained")
