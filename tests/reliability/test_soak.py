"""The soak benchmark's measuring parts (``benchmarks/soak.py``; the soak itself is not a test):
RSS reads follow a real allocation, and the growth check is the hand-computed ratio."""

from __future__ import annotations

import importlib.util
import resource
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parents[2] / "benchmarks" / "soak.py"


@pytest.fixture(scope="module")
def soak():
    spec = importlib.util.spec_from_file_location("soak_benchmark", SOAK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="VmRSS needs Linux /proc")
def test_rss_follows_a_real_allocation(soak):
    before = soak.rss_kib()
    block = bytearray(64 * 2**20)  # 64 MiB, touched page by page
    for i in range(0, len(block), 4096):
        block[i] = 1
    during = soak.rss_kib()
    assert during - before >= 60 * 1024, (before, during)
    # The current RSS stays within the peak the kernel reports independently (KiB on Linux),
    # up to the kernel's per-CPU batching of its memory counters.
    assert during <= resource.getrusage(resource.RUSAGE_SELF).ru_maxrss + 4096
    del block
    assert soak.own_rss_kib()[1] == "VmRSS"


def test_growth_is_measured_from_the_first_sample_after_warmup(soak):
    series = [
        {"step": s, "rss_kib": r} for s, r in [(0, 100), (50, 900), (200, 1000), (250, 1080), (1000, 1040)]
    ]
    g = soak.growth(series, warmup=200)
    assert g == {"from_step": 200, "to_step": 1000, "end": pytest.approx(0.04), "peak": pytest.approx(0.08)}
    # A warm-up that falls between samples starts at the next one.
    assert soak.growth(series, warmup=120)["from_step"] == 200
    with pytest.raises(ValueError, match="need two RSS samples at or after step 1000"):
        soak.growth(series, warmup=1000)
