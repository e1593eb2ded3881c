"""``eval.align_also``: a training job scores its final model a second time with another
alignment stage, beside the first (``metrics.align_<option>.json`` + per-sample tables).

The reference is ``contrastalign-eval checkpoint=... align=<option>``, which builds the model
afresh from the checkpoint with that stage: the second evaluation must equal it sample by sample,
and differ from the run's own evaluation where the stage changes the calibration.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from ca_run_helpers import TINY, describe, run_cli

from contrastalign.config.compose import compose_config
from contrastalign.engine.build import align_alternatives
from contrastalign.evaluation.bootstrap import load_tables

NOISE = "eval.noise=[clean,spatial:graphbev_code]"
RUN = [*TINY, "trainer.max_steps=20", "trainer.lr=0.003", "logger=none", "trainer.progress=false", NOISE]
EVAL = ["eval.max_samples=4", "eval.batch_size=2", "eval.num_workers=0", "trainer.threads=1", NOISE]
FIELDS = ("tokens", "pred_sample", "pred_label", "pred_score", "pred_tp", "gt_count")


def _same_tables(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(
        np.array_equal(getattr(a[k], f), getattr(b[k], f)) for k in a for f in FIELDS
    )


def test_the_second_evaluation_is_the_checkpoint_evaluated_with_that_stage(tmp_path):
    run_dir = tmp_path / "run"
    r = run_cli("contrastalign-train", [*RUN, "eval.align_also=[edges]", f"hydra.run.dir={run_dir}"])
    assert r.returncode == 0, describe(r)
    assert "align=edges (eval.align_also)" in r.stdout and "metrics.align_edges.json" in r.stdout
    second = json.loads((run_dir / "metrics.align_edges.json").read_text())
    assert second["run"]["align"] == "edges" and second["run"]["steps"] == 20
    mine = load_tables(run_dir / "metrics.align_edges.per_sample.npz")
    own = load_tables(run_dir / "per_sample.npz")

    ref = tmp_path / "ref.json"
    ckpt = run_dir / "checkpoints" / "last.pt"
    e = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "align=edges", f"out={ref}"])
    assert e.returncode == 0, describe(e)
    assert _same_tables(mine, load_tables(tmp_path / "ref.per_sample.npz"))
    reference = json.loads(ref.read_text())
    for key in ("clean", "spatial"):
        assert json.dumps(second[key], sort_keys=True) == json.dumps(reference[key], sort_keys=True)
    # Not the run's own stage again: under graphbev_code the estimated calibration moves the
    # predictions (the model predicts boxes, so the tables can tell).
    g = "spatial/graphbev_code"
    assert len(own[g].pred_score) > 0
    assert not np.array_equal(own[g].pred_score, mine[g].pred_score) or len(own[g].pred_score) != len(
        mine[g].pred_score
    )


@pytest.mark.slow
def test_each_job_of_a_multirun_gets_its_second_evaluation(tmp_path):
    """Composing the align option inside the Hydra app leaves the app's state to the sweep's next
    job; lidar_only has no alignment stage, so it warns and writes none."""
    sweep = tmp_path / "multirun"
    args = ["-m", "fusion=concat,lidar_only", *RUN, "eval.noise=[clean]", "eval.max_samples=2"]
    r = run_cli("contrastalign-train", [*args, "eval.align_also=[edges]", f"hydra.sweep.dir={sweep}"])
    assert r.returncode == 0, describe(r)
    assert (sweep / "0" / "metrics.align_edges.json").exists() and (sweep / "1" / "metrics.json").exists()
    assert not (sweep / "1" / "metrics.align_edges.json").exists()
    assert "LidarOnlyFusion has no camera branch" in r.stderr + r.stdout


def test_align_alternatives_compose_each_option_alone():
    cfg = compose_config(["fusion=concat", "eval.align_also=[edges]"])
    nodes = align_alternatives(cfg)
    assert list(nodes) == ["edges"] and nodes["edges"] == compose_config(["align=edges"]).align
    assert align_alternatives(compose_config(["fusion=concat"])) == {}


@pytest.mark.parametrize(
    "overrides,needle",
    [
        (["eval.align_also=[edgez]"], "'edgez' is not an option of align/"),
        (["eval.align_also=[edges,edges]"], "names edges more than once"),
        (["align=edges", "eval.align_also=[edges]"], "align=edges is the run's own align"),
        (["eval.align_also=[none]"], "align=none is the run's own align"),
    ],
)
def test_a_wrong_list_is_refused_before_training(overrides, needle):
    with pytest.raises(ValueError, match=needle):
        align_alternatives(compose_config(["fusion=concat", *overrides]))


def test_a_fusion_without_a_camera_warns_and_has_none():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert align_alternatives(compose_config(["fusion=lidar_only", "eval.align_also=[edges]"])) == {}
    assert any("LidarOnlyFusion has no camera branch" in str(w.message) for w in caught)
