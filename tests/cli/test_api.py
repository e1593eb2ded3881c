"""The Python API of the README (``contrastalign.api``), one test per line, on the tests' trained
run: the detector is the evaluation's model, its predictions are the evaluation's, and the frame
conversions are checked against a hand computation."""

from __future__ import annotations

import importlib.metadata
import math

import numpy as np
import pytest
from ca_run_helpers import TRAINED_STEPS

import contrastalign
from contrastalign import load_detector
from contrastalign.classes import CLASSES
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_dataset
from contrastalign.engine.evaluate import predict_split
from contrastalign.engine.score import score_results
from contrastalign.evaluation.nuscenes_results import read_results, write_results
from contrastalign.evaluation.robustness import evaluate_setting


@pytest.fixture(scope="module")
def det(tiny_run):
    return load_detector(tiny_run[0] / "checkpoints" / "last.pt", device="cpu")


@pytest.fixture(scope="module")
def samples(det):
    source = det.source("val")
    return [source[i] for i in range(3)]


def test_version_is_the_installed_distributions():
    assert contrastalign.__version__ == importlib.metadata.version("contrastalign")


def test_load_detector_gives_the_trained_model_in_eval_mode(det, tiny_run):
    from contrastalign.engine.checkpoint import load_checkpoint

    state = load_checkpoint(tiny_run[0] / "checkpoints" / "last.pt")
    assert not det.model.training and det.device.type == "cpu" and det.step == TRAINED_STEPS
    assert all(p.device.type == "cpu" for p in det.model.parameters())
    own = det.model.state_dict()
    assert all(np.array_equal(own[k].numpy(), v.numpy()) for k, v in state["model"].items())
    assert det.cfg.image.height == 64 and det.cfg.data.num_val == 4  # the training overrides
    with pytest.raises(Exception, match="change the model"):
        load_detector(tiny_run[0] / "checkpoints" / "last.pt", overrides=["fusion.out_channels=8"])


def test_predict_is_the_evaluations_prediction(det, samples):
    out = det.predict(samples)
    assert [p.token for p in out] == [s.token for s in samples]
    assert all(p.boxes.shape[1] == 9 and len(p.boxes) == len(p.scores) == len(p.labels) for p in out)
    assert all(p.frame == "lidar" for p in out)
    assert sum(len(p.boxes) for p in out) > 0
    # The evaluation's path: the dataset's transform, the loader, the same model.
    ds = build_dataset(det.cfg, "val", train=False)
    ev = predict_split(det, ds, det.device, batch_size=2, max_samples=3, progress=False)
    for s, p in zip(samples, out):
        ref = ev[s.token]["pred"]
        assert np.allclose(p.to_global(s).boxes, ref.boxes, atol=1e-4)
        assert np.allclose(p.scores, ref.scores, atol=1e-5) and np.array_equal(p.labels, ref.labels)
    # A Batch of transformed samples gives the same.
    batch = collate([ds[i] for i in range(3)])
    for a, b in zip(det.predict(batch), out):
        assert a.token == b.token and np.allclose(a.boxes, b.boxes, atol=1e-4)


def test_to_global_by_hand(det, samples):
    s = samples[0]
    p = det.predict([s])[0]
    g = p.to_global(s)
    T = np.asarray(s.lidar2global)
    assert g.frame == "global"
    assert np.allclose(g.boxes[:, :3], p.boxes[:, :3] @ T[:3, :3].T + T[:3, 3], atol=1e-9)
    assert np.array_equal(g.boxes[:, 3:6], p.boxes[:, 3:6])
    for b, gb in zip(p.boxes, g.boxes):
        heading = T[:3, :3] @ [math.cos(b[6]), math.sin(b[6]), 0]
        assert math.isclose(math.atan2(heading[1], heading[0]), gb[6], abs_tol=1e-9)
        assert np.allclose((T[:3, :3] @ [b[7], b[8], 0])[:2], gb[7:9], atol=1e-9)
    with pytest.raises(ValueError, match="this prediction is of sample"):
        p.to_global(samples[1])


def test_to_nuscenes_entries(det, samples):
    s = samples[0]
    p = det.predict([s])[0]
    entries = p.to_nuscenes(s)
    g = p.to_global(s)
    assert len(entries) == len(p.boxes)
    for e, b, score, label in zip(entries, g.boxes, g.scores, g.labels):
        assert e["sample_token"] == s.token and e["detection_name"] == CLASSES[label]
        assert e["translation"] == pytest.approx(list(b[:3])) and e["size"] == pytest.approx(
            [b[4], b[3], b[5]]
        )
        assert e["detection_score"] == pytest.approx(float(score))


def test_write_and_score_a_results_file(det, samples, tmp_path):
    """The README's last lines: the whole val split written and scored equals the evaluation."""
    ds = build_dataset(det.cfg, "val", train=False)
    source = det.source("val")
    all_samples = [source[i] for i in range(len(source))]
    out = det.predict(all_samples)
    path = write_results(
        tmp_path / "results.json",
        {s.token: p.to_global(s).as_metric_input() for s, p in zip(all_samples, out)},
        det.results_meta,
    )
    meta, back = read_results(path)
    assert meta == {
        "use_camera": True,
        "use_lidar": True,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
    }
    got = score_results(path, det.cfg.data, split="val")["clean"]
    ref = evaluate_setting(predict_split(det, ds, det.device, progress=False))
    assert got["mAP"] == pytest.approx(ref["mAP"], abs=1e-4) and got["NDS"] == pytest.approx(
        ref["NDS"], abs=1e-4
    )


@pytest.fixture(scope="module")
def bench_source():
    """The bench world's val split (the alignment benchmark's frames), one sample, not cached."""
    from contrastalign.config.compose import compose_config
    from contrastalign.data.dataset import build_source

    cfg = compose_config(["preset=bench", "data.num_val=1", "data.cache_dir=null"])
    return build_source(cfg.data, "val")


def test_estimate_alignment_recovers_a_known_corruption(bench_source):
    from contrastalign import estimate_alignment
    from contrastalign.config.compose import ConfigError
    from contrastalign.data.misalign import Corrupt, calibration_displacement, parse_noise

    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench_source, 0)
    est = estimate_alignment(s)
    truth = s.captured_cam2lidar
    before = np.median(calibration_displacement(s, s.cam2lidar, truth))
    after = np.median(calibration_displacement(s, est.cam2lidar, truth))
    assert after < 0.1 * before and after < 1.0
    assert est.cam2lidar.shape == (6, 4, 4) and np.array_equal(est.told, s.cam2lidar)
    # align.<key> overrides reach the aligner; an unknown key fails with the config's error.
    assert estimate_alignment(s, align="none").structure == "not estimated"
    est2 = estimate_alignment(s, share="shared", estimate_lag=False, blur=(1.5, 0.7))
    assert np.median(calibration_displacement(s, est2.cam2lidar, truth)) < 1.0
    with pytest.raises(ConfigError, match="bogus"):
        estimate_alignment(s, bogus=1)


def test_estimate_alignment_keeps_a_correct_calibration(bench_source):
    from contrastalign import estimate_alignment
    from contrastalign.data.misalign import calibration_displacement

    s = bench_source[0]
    est = estimate_alignment(s)
    assert np.median(calibration_displacement(s, est.cam2lidar, s.cam2lidar)) < 0.5
