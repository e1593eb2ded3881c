"""contrastalign-report on a hand-made multirun directory: grouping by overrides, mean +- std
over seeds, the tables, the CSV and the plots."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from contrastalign.cli.report import main as report_main
from contrastalign.evaluation.report import _natural_key, find_runs, group_runs, write_report


def _metrics(clean, spatial, temporal):
    def entry(m):
        return {
            "mAP": m,
            "NDS": m / 2,
            "breakdown": {
                "lighting": {"day": m, "night": m / 3},
                "distance": {"near": m, "middle": m, "far": m / 2},
                "size": {"small": m / 4, "moderate": m, "large": m},
            },
        }

    return {
        "clean": entry(clean),
        "spatial": {f"dong2023_s{s}": entry(clean - 0.01 * s) for s in range(1, 6)}
        | {"graphbev_code": entry(spatial)},
        "temporal": {f"camera_lag_s{s}": entry(clean - 0.02 * s) for s in range(1, 6)}
        | {"camera_lag_s3": entry(temporal)},
        "RCE": {
            "spatial": {"graphbev_code": (clean - spatial) / clean, "mean": 0.05},
            "temporal": {"camera_lag_s3": (clean - temporal) / clean, "mean": 0.1},
        },
        "run": {"latency_ms": 100.0},
    }


def _job(root, num, overrides, metrics):
    d = root / str(num)
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (d / "metrics.json").write_text(json.dumps(metrics))


def test_report_groups_seeds_and_writes_tables(tmp_path):
    root = tmp_path / "multirun"
    _job(root, 0, ["fusion=concat", "seed=0"], _metrics(0.50, 0.40, 0.30))
    _job(root, 1, ["fusion=concat", "seed=1"], _metrics(0.60, 0.42, 0.36))
    _job(root, 2, ["fusion=contrastalign", "seed=0"], _metrics(0.55, 0.53, 0.50))
    runs = find_runs([root])
    groups = group_runs(runs)
    assert sorted(groups) == ["fusion=concat", "fusion=contrastalign"]
    assert len(groups["fusion=concat"]) == 2
    assert report_main([str(root)]) == 0
    md = (root / "report.md").read_text()
    # concat clean mAP: mean 55.0, sample std of (50, 60) = 7.07.
    assert "| fusion=concat | 2 | 55.0 ± 7.1 | 41.0 ± 1.4 | 33.0 ± 4.2 |" in md
    assert "| fusion=contrastalign | 1 | 55.0 | 53.0 | 50.0 |" in md
    for title in ("Table 2", "Table 5", "Tables 6-8", "spatial severity", "temporal lag"):
        assert title in md
    rows = list(csv.DictReader(open(root / "report.csv")))
    assert len(rows) == 3
    assert float(rows[2]["mAP_graphbev_code"]) == pytest.approx(0.53)
    for png in ("map_vs_spatial.png", "map_vs_temporal.png", "rce.png"):
        assert (root / png).stat().st_size > 1000


def test_report_errors_clearly(tmp_path, capsys):
    assert report_main([str(tmp_path / "nope")]) == 1
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert report_main([str(tmp_path / "empty")]) == 1
    assert "no metrics.json" in capsys.readouterr().err


def test_operational_overrides_do_not_split_groups_and_curves_mean_their_columns(tmp_path):
    root = tmp_path / "multirun"
    m = _metrics(0.50, 0.40, 0.30)
    m["temporal"] = {f"camera_lag_s{i}": {"mAP": 0.5 - 0.05 * i, "NDS": 0.4} for i in range(1, 6)}
    m["temporal"]["lidar_lag_s3"] = {"mAP": 0.0, "NDS": 0.0}
    m["RCE"]["temporal"] = {f"camera_lag_s{i}": 0.1 * i for i in range(1, 6)}
    m["RCE"]["temporal"].update({"lidar_lag_s3": 1.0, "mean": 0.99})
    _job(root, 0, ["fusion=concat", "trainer.progress=False", "trainer.threads=1", "seed=0"], m)
    _job(root, 1, ["fusion=concat", "trainer.progress=True", "seed=1"], m)
    groups = group_runs(find_runs([root]))
    assert list(groups) == ["fusion=concat"] and len(groups["fusion=concat"]) == 2
    md = write_report([root]).read_text()
    # The camera-lag row's mean RCE is the mean of its five columns (10..50 % -> 30 %), not the
    # metrics' own mean over every temporal setting (99 %).
    assert (
        "| fusion=concat | 50.0 ± 0.0 | 45.0 ± 0.0 | 40.0 ± 0.0 | 35.0 ± 0.0 | 30.0 ± 0.0 | 25.0 ± 0.0 | 30.0 ± 0.0 |"
        in md
    )


def test_overrides_common_to_every_run_leave_the_labels(tmp_path):
    """A stage-2 sweep: every job carries the same trainer.init_from; labels name only what
    differs, and the report states the common override once."""
    root = tmp_path / "multirun"
    init = "trainer.init_from=/runs/lidar_pretrain/0/checkpoints/last.pt"
    _job(root, 0, ["fusion=concat", init], _metrics(0.50, 0.40, 0.30))
    _job(root, 1, ["fusion=contrastalign", init], _metrics(0.55, 0.53, 0.50))
    groups = group_runs(find_runs([root]))
    assert sorted(groups) == ["fusion=concat", "fusion=contrastalign"]
    md = write_report([root]).read_text()
    assert f"Common to every run, and left out of the labels: `{init}`." in md
    assert "| fusion=concat | 1 | 50.0 | 40.0 | 30.0 |" in md
    # One configuration alone keeps its full label.
    solo = tmp_path / "solo"
    _job(solo, 0, ["fusion=concat", init], _metrics(0.50, 0.40, 0.30))
    assert list(group_runs(find_runs([solo]))) == [f"fusion=concat {init}"]


def test_eval_noise_does_not_split_groups_and_missing_settings_are_left_out(tmp_path):
    """A sweep that evaluated fewer settings (eval.noise) beside a full one: the same
    configuration; each setting's mean is over the runs that have it."""
    root = tmp_path / "multirun"
    full = _metrics(0.50, 0.40, 0.30)
    few = _metrics(0.60, 0.42, 0.36)
    del few["temporal"]  # evaluated on clean and graphbev_code only
    few["RCE"].pop("temporal")
    _job(root, 0, ["fusion=concat", "seed=0"], full)
    _job(root, 1, ["fusion=concat", 'eval.noise=[clean,"spatial:graphbev_code"]', "seed=1"], few)
    _job(root, 2, ["fusion=contrastalign", 'eval.noise=[clean,"spatial:graphbev_code"]'], few)
    groups = group_runs(find_runs([root]))
    assert sorted(groups) == ["fusion=concat", "fusion=contrastalign"]
    md = write_report([root]).read_text()
    # concat: clean, graphbev_code and its RCE over both runs (55.0 ± 7.1, 41.0 ± 1.4, RCE 20 and
    # 30 % -> 25.0 ± 7.1); camera lag and its RCE from the full run alone (30.0; (0.5 - 0.3) / 0.5).
    assert "| fusion=concat | 2 | 55.0 ± 7.1 | 41.0 ± 1.4 | 30.0 | 25.0 ± 7.1 | 40.0 |" in md
    assert "| fusion=contrastalign | 1 | 60.0 | 42.0 | n/a | 30.0 | n/a |" in md


def test_rows_follow_the_sweeps_job_order_past_job_9(tmp_path):
    """Hydra numbers jobs 0, 1, ..., 11 in the sweep's parameter order; a plain string sort would
    put job 10 before job 2. The report keeps the sweep's order, in its groups and its rows."""
    root = tmp_path / "multirun"
    for num in (11, 2, 10, 0, 1, 9):  # created out of order: the file system's order is not used
        _job(root, num, [f"k={num}"], _metrics(0.5, 0.4, 0.3))
    assert [r.path.name for r in find_runs([root])] == ["0", "1", "2", "9", "10", "11"]
    assert list(group_runs(find_runs([root]))) == ["k=0", "k=1", "k=2", "k=9", "k=10", "k=11"]
    md = write_report([root]).read_text()
    table = md.split("## Noisy misalignment (paper Table 2)")[1].split("##")[0]
    rows = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| k=")]
    assert rows == ["k=0", "k=1", "k=2", "k=9", "k=10", "k=11"]


def test_job_sort_key_takes_only_ascii_digit_runs_as_numbers():
    """``²`` and ``٣`` pass ``str.isdigit``, and ``int("²")`` raises: a path holding them must
    still sort, as text, with the ASCII digit runs around them compared as numbers."""
    paths = [Path(p) for p in ("run1²10/0", "run1²2/0", "run٣/1", "run10/0", "run9/0")]
    order = sorted(paths, key=_natural_key)
    assert [p.as_posix() for p in order] == ["run1²2/0", "run1²10/0", "run9/0", "run10/0", "run٣/1"]


def _tables_job(root, num, overrides, scenes):
    """A job with per-sample tables: ``scenes`` maps a setting key (``clean``,
    ``spatial/graphbev_code``, ...) to (gts, preds); metrics.json holds the metric's values."""
    from contrastalign.evaluation.bootstrap import match_table, save_tables
    from contrastalign.evaluation.metrics import evaluate

    maps = {k: evaluate(g, p).mean_ap for k, (g, p) in scenes.items()}
    m = _metrics(
        maps["clean"], maps.get("spatial/graphbev_code", 0.0), maps.get("temporal/camera_lag_s3", 0.0)
    )
    _job(root, num, overrides, m)
    save_tables({k: match_table(g, p) for k, (g, p) in scenes.items()}, root / str(num) / "per_sample.npz")
    return maps


def _drop(scene, frac, seed):
    """The scene's predictions with a fraction of each sample's boxes removed (a worse model)."""
    import numpy as np

    from contrastalign.evaluation.metrics import SamplePredictions

    gts, preds = scene
    rng = np.random.default_rng(seed)
    out = {}
    for t, p in preds.items():
        keep = rng.uniform(size=len(p.scores)) >= frac
        out[t] = SamplePredictions(p.boxes[keep], p.scores[keep], p.labels[keep])
    return gts, out


def test_report_gives_paired_bootstrap_intervals(tmp_path):
    """lidar_only, concat and a copy of concat: the copy's differences to concat are exactly 0
    with a zero-width interval; every interval contains its own point estimate; the acceptance
    block reads the same numbers."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bootstrap import _scene

    root = tmp_path / "multirun"
    good = _scene(1, n_samples=60, n_classes=4)
    worse = _drop(good, 0.5, 0)
    noisy = _drop(good, 0.35, 1)
    _tables_job(root, 0, ["fusion=lidar_only"], {"clean": worse, "spatial/graphbev_code": worse})
    maps = _tables_job(root, 1, ["fusion=concat"], {"clean": good, "spatial/graphbev_code": noisy})
    _tables_job(root, 2, ["fusion=contrastalign"], {"clean": good, "spatial/graphbev_code": noisy})
    md = write_report([root], replicates=200).read_text()
    assert "## Differences against fusion=concat, with 95 % intervals" in md
    assert (
        "| fusion=contrastalign | +0.0 [+0.0, +0.0] | +0.0 [+0.0, +0.0] | n/a | 1.00 [1.00, 1.00] | n/a |"
        in md
    )
    loss = 100 * (maps["clean"] - maps["spatial/graphbev_code"])
    section = md.split("## Loss under misalignment, with 95 % intervals")[1].split("##")[0]
    row = next(line for line in section.splitlines() if line.startswith("| fusion=concat |"))
    point, lo, hi = (float(x) for x in re.findall(r"[+-]\d+\.\d", row.split("|")[3]))
    assert point == pytest.approx(loss, abs=0.06) and lo <= point <= hi and lo > 0
    assert "(a) concat − lidar_only, clean" in md and "**holds**" in md


def test_evaluation_records_beside_a_run_are_not_jobs(tmp_path):
    """contrastalign-eval writes <run>/eval/<date>_<time>/metrics.json (with checkpoint.json);
    the report counts the training runs only."""
    root = tmp_path / "multirun"
    _job(root, 0, ["fusion=concat"], _metrics(0.50, 0.40, 0.30))
    record = root / "0" / "eval" / "2026-12-21_10-00-00"
    record.mkdir(parents=True)
    (record / "metrics.json").write_text(json.dumps(_metrics(0.1, 0.1, 0.1)))
    (record / "checkpoint.json").write_text("{}")
    (root / "0" / "eval" / "metrics.json").write_text(json.dumps(_metrics(0.2, 0.2, 0.2)))  # the old layout
    runs = find_runs([root])
    assert len(runs) == 1 and runs[0].metrics_file == root / "0" / "metrics.json"


def _align_job(root, num, option, scenes):
    """A job's second evaluation with ``align=<option>`` (engine/build.py:evaluate_with_align):
    metrics.align_<option>.json and its per-sample tables beside the job's metrics.json."""
    from contrastalign.evaluation.bootstrap import match_table, save_tables
    from contrastalign.evaluation.metrics import evaluate

    maps = {k: evaluate(g, p).mean_ap for k, (g, p) in scenes.items()}
    m = _metrics(maps["clean"], maps["spatial/graphbev_code"], 0.0)
    (root / str(num) / f"metrics.align_{option}.json").write_text(json.dumps(m))
    tables = {k: match_table(g, p) for k, (g, p) in scenes.items()}
    save_tables(tables, root / str(num) / f"metrics.align_{option}.per_sample.npz")
    return maps


def _points(md: str, title: str, label: str) -> list[float]:
    """The point estimates (points of mAP) of ``label``'s row in the section ``title``."""
    section = md.split(f"## {title}")[1].split("\n## ")[0]
    row = next(line for line in section.splitlines() if line.startswith(f"| {label} |"))
    return [float(re.findall(r"[+-]?\d+\.\d+|n/a", cell)[0]) for cell in row.split("|")[2:4]]


def test_align_also_evaluations_are_runs_and_each_reference_gets_its_table(tmp_path, capsys):
    """The alignment sweep's layout (sweeps/alignment.yaml): each fused job's align=edges
    evaluation is a configuration of its own; --reference twice gives one differences table per
    reference, with points equal to the metric's own mAP differences (metrics.evaluate)."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bootstrap import _scene

    root = tmp_path / "multirun"
    good = _scene(2, n_samples=60, n_classes=4)
    worse, noisy, aligned = _drop(good, 0.5, 0), _drop(good, 0.4, 1), _drop(good, 0.1, 2)
    lid = _tables_job(root, 0, ["alignment_job=lidar_only"], {"clean": worse, "spatial/graphbev_code": worse})
    cat = _tables_job(
        root, 1, ["alignment_job=concat_misaligned"], {"clean": good, "spatial/graphbev_code": noisy}
    )
    cat_edges = _align_job(root, 1, "edges", {"clean": good, "spatial/graphbev_code": aligned})
    runs = find_runs([root])
    assert [(r.metrics_file.name, r.label) for r in runs] == [
        ("metrics.json", "alignment_job=lidar_only"),
        ("metrics.json", "alignment_job=concat_misaligned"),
        ("metrics.align_edges.json", "align=edges alignment_job=concat_misaligned"),
    ]
    refs = ["alignment_job=lidar_only", "alignment_job=concat_misaligned"]
    args = [str(root), "--replicates", "200"] + [a for r in refs for a in ("--reference", r)]
    assert report_main(args) == 0
    md = (root / "report.md").read_text()
    for ref in refs:
        assert f"## Differences against {ref}, with 95 % intervals" in md
    g = "spatial/graphbev_code"
    title = "Differences against alignment_job=lidar_only, with 95 % intervals"
    assert _points(md, title, "alignment_job=concat_misaligned") == pytest.approx(
        [100 * (cat["clean"] - lid["clean"]), 100 * (cat[g] - lid[g])], abs=0.06
    )
    title = "Differences against alignment_job=concat_misaligned, with 95 % intervals"
    assert _points(md, title, "align=edges alignment_job=concat_misaligned") == pytest.approx(
        [0.0, 100 * (cat_edges[g] - cat[g])], abs=0.06
    )
    assert cat_edges[g] > cat[g]  # the test's alignment helps, so the row is not trivially 0
    # lidar_only loses nothing under a camera error (RCE 0): no RCE ratio against it, not a crash.
    section = md.split("## Differences against alignment_job=lidar_only")[1].split("\n## ")[0]
    row = next(
        line for line in section.splitlines() if line.startswith("| alignment_job=concat_misaligned |")
    )
    assert row.split("|")[5].strip() == "n/a"
    with pytest.raises(ValueError, match="'fusion=nope' is not a configuration"):
        write_report([root], reference=["alignment_job=lidar_only", "fusion=nope"], replicates=20)
    with pytest.raises(ValueError, match="twice"):
        write_report([root], reference=[refs[0], refs[0]], replicates=20)
    capsys.readouterr()
