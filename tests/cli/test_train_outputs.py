"""What one ``contrastalign-train`` run leaves behind: the output layout, metrics.json's shape,
the TensorBoard events (losses, lr, throughput, hparams) and the rerun recording (timelines,
LiDAR, cameras, boxes, BEV maps, loss curves). One tiny run is shared by all these tests."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import rerun.chunk as rc
import torch
from ca_run_helpers import TINY, TRAINED_ARGS, TRAINED_EVERY, TRAINED_STEPS, bin_path
from rrd_utils import column_values, entity_components, rrd_verify

from contrastalign.classes import CAMERAS, CLASSES
from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_dataset
from contrastalign.engine.checkpoint import load_checkpoint
from contrastalign.models.detector import build_detector

BEV_MAPS = ("camera", "lidar", "fused", "heatmap")
STEPS = TRAINED_STEPS
EVALS = list(range(TRAINED_EVERY, STEPS + 1, TRAINED_EVERY))  # evaluation and checkpoint steps


@pytest.fixture(scope="module")
def loss_names():
    """The loss terms a training forward of this model returns (computed here, independently)."""
    cfg = compose_config(TRAINED_ARGS)
    torch.manual_seed(0)
    model = build_detector(cfg).train()
    ds = build_dataset(cfg, "train")
    return sorted(model(collate([ds[0], ds[1]])))


def test_output_layout(tiny_run):
    run, r = tiny_run
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best.pt", "last.pt"]
    assert {"config.yaml", "overrides.yaml", "hydra.yaml"} <= {p.name for p in (run / ".hydra").iterdir()}
    assert (run / "metrics.json").is_file() and (run / "recording.rrd").is_file()
    assert list((run / "tb").glob("events.out.tfevents.*"))
    last = load_checkpoint(run / "checkpoints" / "last.pt")
    best = load_checkpoint(run / "checkpoints" / "best.pt")
    assert last["step"] == STEPS
    history = last["hooks"]["EvalHook"]["history"]
    assert [s for s, _ in history] == EVALS
    # best.pt is the step with the highest validation mAP (the first one on ties).
    maps = [m["mAP"] for _, m in history]
    assert best["step"] == history[maps.index(max(maps))][0]
    assert last["hooks"]["EvalHook"]["best"] == max(maps)
    assert f"run directory : {run}" in r.stdout
    assert "setting" in r.stdout and "mAP" in r.stdout and "NDS" in r.stdout  # the metrics table


def test_metrics_json_shape(tiny_run):
    m = json.loads((tiny_run[0] / "metrics.json").read_text())
    assert {"clean", "spatial", "temporal", "RCE", "skipped", "run"} <= set(m)
    entry_keys = {
        "mAP",
        "NDS",
        "per_class",
        "tp_errors",
        "ap_by_threshold",
        "breakdown",
        "num_samples",
        "setting",
    }
    assert entry_keys <= set(m["clean"])
    assert set(m["clean"]["per_class"]) == set(CLASSES)
    assert {"distance", "size", "lighting"} <= set(m["clean"]["breakdown"])
    assert m["clean"]["num_samples"] == 4 and m["clean"]["setting"] == "clean"
    assert list(m["spatial"]) == ["dong2023_s3"] and m["temporal"] == {}
    assert entry_keys <= set(m["spatial"]["dong2023_s3"])
    clean, noisy = m["clean"]["mAP"], m["spatial"]["dong2023_s3"]["mAP"]
    expected = (clean - noisy) / clean if clean > 0 else math.nan
    got = m["RCE"]["spatial"]["dong2023_s3"]
    assert (math.isnan(got) and math.isnan(expected)) or got == pytest.approx(expected)
    assert set(m["RCE"]["spatial"]) == {"dong2023_s3", "mean"} and m["RCE"]["temporal"] == {}
    assert m["run"]["steps"] == STEPS and m["run"]["world_size"] == 1


def test_tensorboard_scalars_and_hparams(tiny_run, loss_names):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    run = tiny_run[0]
    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for name in [*loss_names, "loss", "lr", "samples_per_s"]:
        assert f"train/{name}" in tags, f"train/{name} not in {sorted(tags)}"
        assert [e.step for e in acc.Scalars(f"train/{name}")] == list(range(1, STEPS + 1))  # log_every=1
    lrs = [e.value for e in acc.Scalars("train/lr")]
    assert all(0 < v <= 3e-3 * (1 + 1e-6) for v in lrs)  # below max lr (events store float32)
    assert all(e.value > 0 for e in acc.Scalars("train/samples_per_s"))
    assert [e.step for e in acc.Scalars("val/mAP")] == EVALS
    # The BEV maps of the training steps that logger.viz_every picks (and step 1), and those of
    # the first evaluation frame.
    images = set(acc.Tags()["images"])
    assert {f"bev/{b}" for b in BEV_MAPS} | {f"bev/eval_{b}" for b in BEV_MAPS} <= images
    assert [e.step for e in acc.Images("bev/fused")] == [1, *EVALS]

    content = acc.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hp = start.session_start_info.hparams
    assert hp["fusion"].string_value == "ConcatFusion"
    assert hp["trainer.max_steps"].number_value == STEPS
    assert hp["k"].number_value == 8 and hp["tau"].number_value == pytest.approx(0.1)
    exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"])
    assert {"hparam/mAP", "hparam/NDS"} <= {mi.name.tag for mi in exp.experiment.metric_infos}
    metrics = json.loads((run / "metrics.json").read_text())
    for key in ("mAP", "NDS"):
        assert acc.Scalars(f"hparam/{key}")[-1].value == pytest.approx(metrics["clean"][key], abs=1e-6)


def _timeline(path, entity: str, timeline: str) -> list:
    vals = []
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path == entity:
            rb = chunk.to_record_batch()
            if timeline in rb.schema.names:
                vals.extend(rb.column(timeline).to_pylist())
    return vals


def test_rerun_recording(tiny_run, loss_names):
    path = tiny_run[0] / "recording.rrd"
    v = rrd_verify(path, bin_path("rerun"))
    assert v.returncode == 0, v.stderr
    ents = entity_components(path)
    # Evaluation frames: 2 per setting (logger.rerun_frames=2), clean then dong2023_s3.
    assert sorted(_timeline(path, "/world/lidar", "frame")) == [0, 1, 2, 3]
    assert "Points3D:positions" in ents["/world/lidar"]
    for cam in CAMERAS:
        comps = ents[f"/world/cams/{cam}"]
        assert "Pinhole:image_from_camera" in comps and "Transform3D:translation" in comps
        assert {"Image:buffer", "EncodedImage:blob"} & comps
    for who in ("gt", "pred"):
        assert {"Boxes3D:centers", "Boxes3D:class_ids", "Boxes3D:labels"} <= ents[f"/world/{who}"]
    for name in BEV_MAPS:
        assert "Image:buffer" in ents[f"/bev/{name}"]
        assert sorted(_timeline(path, f"/bev/{name}", "frame")) == [0, 1, 2, 3]
        # The training steps of logger.viz_every (and step 1), on the step timeline.
        assert sorted(_timeline(path, f"/bev/{name}", "step")) == [1, *EVALS]
    assert sorted(_timeline(path, "/world/gt_counterparts", "step")) == [1, *EVALS]
    # Loss curves on the step timeline; validation and final metrics as scalars too.
    for name in [*loss_names, "loss", "lr"]:
        assert "Scalars:scalars" in ents[f"/train/{name}"]
        assert sorted(_timeline(path, f"/train/{name}", "step")) == list(range(1, STEPS + 1))
    assert sorted(_timeline(path, "/val/mAP", "step")) == EVALS
    metrics = json.loads((tiny_run[0] / "metrics.json").read_text())
    for key in ("mAP", "NDS"):
        (value,) = column_values(path, f"/eval/{key}", "Scalars:scalars")
        assert np.asarray(value).item() == pytest.approx(metrics["clean"][key], abs=1e-9)
        assert _timeline(path, f"/eval/{key}", "step") == [STEPS]

    # Frame 0 is validation sample 0: its GT boxes come from the dataset built here.
    sample = build_dataset(compose_config(TRAINED_ARGS), "val", train=False)[0]
    centers = np.asarray(column_values(path, "/world/gt", "Boxes3D:centers", "frame")[0])
    np.testing.assert_allclose(centers, sample.boxes[:, :3], atol=1e-4)
    ids = column_values(path, "/world/gt", "Boxes3D:class_ids", "frame")[0]
    labels = column_values(path, "/world/gt", "Boxes3D:labels", "frame")[0]
    assert list(ids) == list(sample.labels)
    assert labels == [CLASSES[i] for i in sample.labels]
    pred_ids = column_values(path, "/world/pred", "Boxes3D:class_ids")[0]
    pred_labels = column_values(path, "/world/pred", "Boxes3D:labels")[0]
    assert len(pred_ids) == len(pred_labels) > 0
    for i, text in zip(pred_ids, pred_labels):
        cls, score = text.rsplit(" ", 1)
        assert cls == CLASSES[i] and 0.0 <= float(score) <= 1.0
    n_points = len(np.asarray(column_values(path, "/world/lidar", "Points3D:positions", "frame")[0]))
    assert n_points == len(sample.points)


def test_knob_warning_names_knob_and_fusion(tmp_path):
    from ca_run_helpers import describe, run_cli

    args = [*TINY, "fusion=concat", "k=8", "trainer.max_steps=1", "logger=none", "eval.max_samples=2"]
    r = run_cli("contrastalign-train", [*args, f"hydra.run.dir={tmp_path}"])
    assert r.returncode == 0, describe(r)
    line = next((x for x in r.stderr.splitlines() if "override 'k=8'" in x), None)
    assert line is not None, describe(r)
    assert "ignored by the chosen fusion" in line and "ConcatFusion" in line
    assert (tmp_path / "metrics.json").is_file()


def test_train_log_holds_what_the_run_printed(tiny_run):
    """train.log (Hydra's job logging) holds the terminal's lines: the final table, the run
    directory, the progress lines (stderr), each timestamped."""
    run, r = tiny_run
    log = (run / "train.log").read_text()
    printed = [x.strip() for x in (r.stdout + r.stderr).splitlines() if x.strip()]
    table = [
        x for x in printed if x.startswith(("clean", "spatial/", "run directory", "metrics ", "wall time"))
    ]
    progress = [x for x in printed if x.startswith("train step")]
    assert len(table) >= 4 and progress, printed
    for line in table + progress:
        assert line in log, f"{line!r} was printed but is not in train.log"
    assert log.startswith("[20") and "[contrastalign.progress][INFO] train step" in log
