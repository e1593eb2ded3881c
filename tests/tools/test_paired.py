"""tools/paired.py: the paired difference of two evaluations, against the metric itself."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from contrastalign.evaluation.bootstrap import match_table, save_tables
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions, evaluate

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("paired_tool", ROOT / "tools" / "paired.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paired_tool"] = mod
    spec.loader.exec_module(mod)
    return mod


def _evaluation(seed: int, noise: float):
    rng = np.random.default_rng(seed)
    gts, preds = {}, {}
    for s in range(10):
        m = 1 + int(rng.integers(0, 5))
        g = np.zeros((m, 9))
        g[:, :2] = rng.uniform(-30, 30, size=(m, 2))
        g[:, 3:6] = 2.0
        labels = np.zeros(m, dtype=np.int64)
        p = g.copy()
        p[:, :2] += rng.normal(0, noise, size=(m, 2))
        gts[f"t{s}"] = SampleGroundTruth(g, labels, np.full(m, -1), np.full(m, 5), np.zeros(2))
        preds[f"t{s}"] = SamplePredictions(p, rng.uniform(0.1, 1, m), labels)
    return gts, preds


def _write(dirpath: Path, gts, preds) -> Path:
    dirpath.mkdir()
    (dirpath / "metrics.json").write_text(json.dumps({"clean": {"mAP": evaluate(gts, preds).mean_ap}}))
    save_tables({"clean": match_table(gts, preds)}, dirpath / "per_sample.npz")
    return dirpath


def test_the_difference_and_its_interval(tmp_path, capsys):
    tool = _tool()
    gts, good = _evaluation(0, 0.3)
    _, bad = _evaluation(0, 1.5)
    a, b = _write(tmp_path / "a", gts, bad), _write(tmp_path / "b", gts, good)
    assert tool.main([str(a), str(b), "--replicates", "300", "--json", str(tmp_path / "o.json")]) == 0
    (row,) = json.loads((tmp_path / "o.json").read_text())["rows"]
    # The point values are the metric's on the full set; the interval brackets the difference.
    assert row["map_a"] == pytest.approx(evaluate(gts, bad).mean_ap, abs=1e-12)
    assert row["map_b"] == pytest.approx(evaluate(gts, good).mean_ap, abs=1e-12)
    assert row["diff"] > 0 and row["ci95"][0] <= row["diff"] <= row["ci95"][1]
    assert "clean" in capsys.readouterr().out
    # An evaluation against itself: every paired resample differs by exactly 0.
    tool.main([str(a), str(a), "--replicates", "50", "--json", str(tmp_path / "s.json")])
    (same,) = json.loads((tmp_path / "s.json").read_text())["rows"]
    assert same["diff"] == 0 and same["ci95"] == [0.0, 0.0]


def test_evaluations_without_per_sample_tables_are_refused(tmp_path):
    tool = _tool()
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metrics.json").write_text("{}")
    with pytest.raises(SystemExit, match="no per-sample tables"):
        tool.main([str(tmp_path / "old"), str(tmp_path / "old")])


def test_a_pair_compares_one_setting_of_a_with_another_of_b(tmp_path):
    tool = _tool()
    gts, good = _evaluation(0, 0.3)
    _, bad = _evaluation(0, 1.5)
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "metrics.json").write_text("{}")
    (b / "metrics.json").write_text("{}")
    save_tables({"clean": match_table(gts, good), "spatial/x": match_table(gts, bad)}, a / "per_sample.npz")
    save_tables({"clean": match_table(gts, bad), "spatial/x": match_table(gts, good)}, b / "per_sample.npz")
    out = tmp_path / "o.json"
    assert (
        tool.main([str(a), str(b), "--pair", "clean=spatial/x", "--replicates", "50", "--json", str(out)])
        == 0
    )
    (row,) = json.loads(out.read_text())["rows"]
    # A's clean and B's spatial/x hold the same predictions: every paired resample differs by 0.
    assert row["setting"] == "clean -> spatial/x"
    assert row["map_a"] == pytest.approx(evaluate(gts, good).mean_ap, abs=1e-12)
    assert row["diff"] == 0 and row["ci95"] == [0.0, 0.0]
    with pytest.raises(SystemExit, match="B has no setting 'temporal/y'"):
        tool.main([str(a), str(b), "--pair", "clean=temporal/y"])
    with pytest.raises(SystemExit, match="SETTING_A=SETTING_B"):
        tool.main([str(a), str(b), "--pair", "clean"])
