"""Distributed faults: whichever rank raises, the whole torchrun job exits non-zero within a
bounded time (no hang until the 600 s process-group timeout) and shows that rank's error.

Rank 1 failing is ``tests/engine/test_ddp.py::test_one_failing_rank_ends_the_job``; here rank 0,
the rank that does the I/O and that the others wait for in every collective, fails instead.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest
from ca_run_helpers import TINY, bin_path, describe, subprocess_env

pytestmark = pytest.mark.slow  # a torchrun job of 2 processes: ~30-60 s on 2 shared cores

ENTRY = Path(__file__).resolve().parents[1] / "engine" / "ddp_fail_entry.py"


def test_rank_zero_failing_ends_the_job_with_its_error(tmp_path):
    env = subprocess_env()
    env["CONTRASTALIGN_TEST_FAIL_RANK"] = "0"
    args = [*TINY, "device=cpu", "trainer.max_steps=20", "trainer.progress=false", "logger=none"]
    t0 = time.monotonic()
    r = subprocess.run(
        [
            bin_path("torchrun"),
            "--standalone",
            "--nproc_per_node=2",
            str(ENTRY),
            *args,
            f"hydra.run.dir={tmp_path}/run",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    seconds = time.monotonic() - t0
    assert r.returncode != 0, describe(r)
    out = r.stdout + r.stderr
    assert "injected failure on rank 0" in out, describe(r)
    # torchrun's summary names rank 0 as the root cause (rank 1 was then stopped).
    assert "Root Cause (first observed failure)" in out, describe(r)
    assert "rank      : 0 (local_rank: 0)" in out.split("Root Cause (first observed failure)", 1)[1], (
        describe(r)
    )
    assert seconds < 120, f"torchrun took {seconds:.0f} s to end after rank 0 failed"
    assert not (tmp_path / "run" / "metrics.json").exists()
    assert not (tmp_path / "run" / "checkpoints").exists(), "a checkpoint was written after the failure"
