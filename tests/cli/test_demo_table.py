"""The README's demo table per machine kind: ``make demo`` on this machine prints the README's
row for its kind (vector width, torch threads). The slow test runs the demo (``make demo``'s
command) or reads a finished run (``CONTRASTALIGN_DEMO_RUN=RUN_DIR``); the fast ones check that
the README's table parses and that the kind is read right from ``/proc/cpuinfo`` flags."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from ca_run_helpers import describe, run_cli

from contrastalign.evaluation.table import format_metrics_table

README = Path(__file__).resolve().parents[2] / "README.md"
SETTINGS = ("clean", "spatial/dong2023_s3", "temporal/camera_lag_s3")
HEADER = "| machine kind | torch threads |"
# torch.backends.cpu.get_cpu_capability() -> the README's name of the kind.
CAPABILITY = {"AVX512": "AVX-512", "AVX2": "AVX2"}


def machine_kind(cpuinfo: str) -> str | None:
    """AVX-512 (torch's AVX512 kernels need avx512f, bw, vl and dq), AVX2 (avx2 and fma), or None."""
    flags = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags |= set(line.split(":", 1)[1].split())
    if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags:
        return "AVX-512"
    if {"avx2", "fma"} <= flags:
        return "AVX2"
    return None


def readme_rows(text: str) -> dict[tuple[str, int], dict[str, tuple[str, ...]]]:
    """(kind, threads) -> setting -> (mAP, NDS[, RCE]) as printed, from the README's table."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(HEADER))
    rows = {}
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        values = [tuple(v.strip() for v in c.split("/")) for c in cells[2:5]]
        rows[(cells[0], int(cells[1]))] = dict(zip(SETTINGS, values))
    return rows


def printed_rows(metrics: dict) -> dict[str, tuple[str, ...]]:
    """setting -> (mAP, NDS[, RCE]) as ``contrastalign-train`` prints them."""
    out = {}
    for line in format_metrics_table(metrics).splitlines():
        name, *values = re.split(r"\s{2,}", line.strip())
        if name in SETTINGS:
            out[name] = tuple(v for v in values if v != "-")
    return out


def test_the_readme_has_a_row_per_measured_kind():
    rows = readme_rows(README.read_text())
    assert {("AVX-512", 2), ("AVX2", 2), ("AVX2", 1)} <= set(rows)
    for row in rows.values():
        assert [len(row[s]) for s in SETTINGS] == [2, 3, 3]
        assert all(re.fullmatch(r"\d+\.\d", v) for values in row.values() for v in values)


@pytest.mark.parametrize(
    "flags,kind",
    [
        ("fpu sse2 avx avx2 fma avx512f avx512dq avx512bw avx512vl", "AVX-512"),
        ("fpu sse2 avx avx2 fma avx512f", "AVX2"),  # AVX-512 foundation alone: torch stays at AVX2
        ("fpu sse2 avx avx2 fma", "AVX2"),
        ("fp asimd evtstrm aes", None),  # an ARM machine
    ],
)
def test_the_machine_kind_is_read_from_the_cpu_flags(flags, kind):
    assert machine_kind(f"processor\t: 0\nflags\t\t: {flags}\n\nprocessor\t: 1\nflags\t\t: {flags}\n") == kind


@pytest.mark.slow
def test_the_demo_prints_the_readmes_row_for_this_machine(tmp_path):
    kind = machine_kind(Path("/proc/cpuinfo").read_text()) if Path("/proc/cpuinfo").exists() else None
    if kind is None:
        pytest.skip("neither AVX2 nor AVX-512 in /proc/cpuinfo's flags: the README has no row for this kind")
    given = os.environ.get("CONTRASTALIGN_DEMO_RUN")
    if given:
        run = Path(given)
    else:
        run = tmp_path / "demo"
        # make demo's command (Makefile `demo`), one torch thread as every test process here.
        r = run_cli("contrastalign-train", [f"hydra.run.dir={run}"], timeout=3600)
        assert r.returncode == 0, describe(r)
    metrics = json.loads((run / "metrics.json").read_text())
    ran_on = CAPABILITY.get(metrics["run"]["cpu_capability"], metrics["run"]["cpu_capability"])
    threads = int(metrics["run"]["threads"])
    printed = printed_rows(metrics)
    row = readme_rows(README.read_text()).get((ran_on, threads))
    if row is None:
        pytest.skip(
            f"the README has no demo row for {ran_on} with {threads} torch thread(s); this run printed "
            f"{printed}: add it as that kind's row"
        )
    assert printed == row, (
        f"{run} ({ran_on}, {threads} thread(s)) printed {printed}; the README's row is {row}"
    )
