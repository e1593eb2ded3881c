"""The pixel-displacement table in docs/evaluation.md is what the code computes."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from contrastalign.config.compose import compose_config
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import parse_noise, projected_displacement

REPO_ROOT = Path(__file__).resolve().parents[2]

SPECS = {
    "dong2023_s1": "spatial:dong2023:1",
    "dong2023_s2": "spatial:dong2023:2",
    "dong2023_s3": "spatial:dong2023:3",
    "dong2023_s4": "spatial:dong2023:4",
    "dong2023_s5": "spatial:dong2023:5",
    "graphbev_code": "spatial:graphbev_code",
    "dong2023_s3_rigid": "spatial:dong2023:3:rigid",
    "graphbev_code_rigid": "spatial:graphbev_code:rigid",
    "rot1deg_trans0m": "spatial:rot_deg=1,trans_m=0",
    "rot0deg_trans0.5m": "spatial:rot_deg=0,trans_m=0.5",
}


def _doc_table():
    text = (REPO_ROOT / "docs" / "evaluation.md").read_text()
    rows = {}
    for m in re.finditer(r"^\| (\S+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$", text, re.M):
        rows[m.group(1)] = [float(m.group(i)) for i in range(2, 6)]
    return rows


def _medians(samples):
    out = {}
    for name, spec in SPECS.items():
        d = np.concatenate([projected_displacement(s, parse_noise(spec)) for s in samples])
        out[name] = (float(np.median(d)), float(np.percentile(d, 90)))
    return out


def test_zero_noise_moves_nothing():
    src = build_source(compose_config([]).data, "val")
    d = projected_displacement(src[0], parse_noise("spatial:rot_deg=0,trans_m=0"))
    assert len(d) > 1000 and float(np.abs(d).max()) == 0.0


def test_synthetic_displacements_match_the_docs():
    table = _doc_table()
    assert set(SPECS) <= set(table), "docs/evaluation.md lacks rows for some settings"
    src = build_source(compose_config([]).data, "val")
    got = _medians([src[i] for i in range(8)])
    for name, (med, p90) in got.items():
        assert med == pytest.approx(table[name][0], rel=0.02), name
        assert p90 == pytest.approx(table[name][1], rel=0.02), name
    # Severity grows the displacement monotonically.
    meds = [got[f"dong2023_s{s}"][0] for s in range(1, 6)]
    assert all(a < b for a, b in zip(meds, meds[1:]))


def test_nuscenes_displacements_match_the_docs(nusc_mini2):
    table = _doc_table()
    src = build_source(compose_config(["data=nuscenes", f"data.root={nusc_mini2}"]).data, "val")
    got = _medians([src[i] for i in range(len(src))])
    for name, (med, p90) in got.items():
        assert med == pytest.approx(table[name][2], rel=0.02), name
        assert p90 == pytest.approx(table[name][3], rel=0.02), name
