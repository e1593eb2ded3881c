"""The soak benchmark's measuring parts (``benchmarks/soak.py``; the soak itself is not a test):
RSS reads follow a real allocation, and the growth check is the hand-computed ratio."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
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
    # In a fresh interpreter, on a fresh anonymous mapping: inside the test session the allocator
    # may hand back pages that are already resident, and the RSS would not move.
    code = (
        "import importlib.util, mmap, resource, sys\n"
        "spec = importlib.util.spec_from_file_location('soak_benchmark', sys.argv[1])\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "before = m.rss_kib()\n"
        "block = mmap.mmap(-1, 64 * 2**20)\n"
        "for i in range(0, len(block), 4096): block[i] = 1\n"
        "print(before, m.rss_kib(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, m.own_rss_kib()[1])\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(SOAK)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    before, during, peak, how = r.stdout.split()
    before, during, peak = int(before), int(during), int(peak)
    assert during - before >= 60 * 1024, (before, during)
    # The current RSS stays within the peak the kernel reports independently (KiB on Linux),
    # up to the kernel's per-CPU batching of its memory counters.
    assert during <= peak + 4096
    assert how == "VmRSS"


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
