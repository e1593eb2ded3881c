"""``run_robustness`` over noise settings with a test predictor (GT with controlled jitter).

The predictor lives here, not in the library: it reads the GT from the batch and degrades its
boxes in proportion to how wrong the calibration it is told is (spatial), or drops everything
when the camera images it gets are from an earlier time (temporal). So the expected metric
changes are known in advance.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from factories import make_sample
from omegaconf import OmegaConf

from contrastalign.data.dataset import DetectionDataset
from contrastalign.data.misalign import parse_noise
from contrastalign.engine.evaluate import run_robustness
from contrastalign.evaluation.robustness import rce, write_metrics


class FakeSource:
    """Six random samples; ``lagged('camera')`` returns black images (a visible marker)."""

    split = "val"

    def __init__(self, n=6):
        self.samples = [make_sample(seed=100 + i, n_boxes=10, token=f"s{i}") for i in range(n)]

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]

    def lagged(self, i, lag_s, modality):
        s = self.samples[i]
        if modality == "camera":
            return s.replace(images=np.zeros_like(s.images))
        return s


class JitterPredictor:
    """GT boxes, shifted along x by ``alpha`` x (Frobenius error of the told cam2lidar)."""

    def __init__(self, source, alpha=4.0):
        self.true = {s.token: torch.from_numpy(s.cam2lidar).float() for s in source.samples}
        self.alpha = alpha

    def __call__(self, batch):
        dets = []
        for i, meta in enumerate(batch.meta):
            boxes = torch.from_numpy(meta["boxes"]).float().clone()
            err = float(torch.linalg.norm(batch.cam2lidar[i] - self.true[meta["token"]]))
            boxes[:, 0] += self.alpha * err
            keep = torch.ones(len(boxes), dtype=torch.bool)
            if float(batch.images[i].max()) == 0.0:
                keep[:] = False  # "temporal": the camera shows nothing useful
            dets.append(
                {
                    "boxes": boxes[keep],
                    "scores": torch.linspace(0.9, 0.5, len(boxes))[keep],
                    "labels": torch.from_numpy(meta["labels"])[keep],
                }
            )
        return dets, {}


def _cfg():
    return OmegaConf.create(
        {"eval": {"batch_size": 2, "num_workers": 0, "max_samples": None, "seed": 0, "breakdown": True}}
    )


def test_robustness_metrics_shape_and_rce(tmp_path):
    src = FakeSource()
    predictor = JitterPredictor(src)
    settings = [
        parse_noise(s) for s in ("clean", "spatial:dong2023:1", "spatial:graphbev_code", "temporal:3")
    ]
    frames = []

    class Logger:
        def log_eval_frame(self, frame, data):
            frames.append((frame, data["setting"], data["images"].shape))

    metrics = run_robustness(
        predictor,
        _cfg(),
        settings,
        torch.device("cpu"),
        logger=Logger(),
        frames=2,
        progress=False,
        dataset_fn=lambda corruption: DetectionDataset(src, corruption=corruption),
    )
    clean = metrics["clean"]
    # Perfect predictions: AP = 1 for every class with evaluated GT, 0 for the others.
    present = [c for c, v in clean["per_class"].items() if v["num_gt"] > 0]
    assert clean["mAP"] == pytest.approx(len(present) / 10)
    assert set(clean["breakdown"]) == {"distance", "size", "lighting"}
    assert clean["num_samples"] == 6
    # dong2023 s1 moves boxes by ~alpha * 0.02 m: barely any change; graphbev_code by metres.
    s1 = metrics["spatial"]["dong2023_s1"]["mAP"]
    gb = metrics["spatial"]["graphbev_code"]["mAP"]
    assert gb < s1 <= clean["mAP"] + 1e-12
    assert metrics["RCE"]["spatial"]["graphbev_code"] == pytest.approx((clean["mAP"] - gb) / clean["mAP"])
    # Temporal: the camera is useless -> no predictions -> mAP 0, RCE 1.
    assert metrics["temporal"]["camera_lag_s3"]["mAP"] == 0.0
    assert metrics["RCE"]["temporal"]["camera_lag_s3"] == pytest.approx(1.0)
    assert metrics["RCE"]["temporal"]["mean"] == pytest.approx(1.0)
    # The spatial mean is over the graded series only (dong2023_s1), not graphbev_code.
    assert metrics["RCE"]["spatial"]["mean"] == pytest.approx(metrics["RCE"]["spatial"]["dong2023_s1"])
    # Two frames per setting, on distinct frame indices.
    assert len(frames) == 8 and len({f[0] for f in frames}) == 8
    path = write_metrics(metrics, tmp_path / "metrics.json")
    back = json.loads(path.read_text())
    assert back["clean"]["mAP"] == pytest.approx(clean["mAP"])
    assert set(back) >= {"clean", "spatial", "temporal", "RCE"}


def test_unavailable_temporal_lag_is_skipped_with_reason():
    from contrastalign.data.source import TemporalLagUnavailable

    class NoLag(FakeSource):
        def lagged(self, i, lag_s, modality):
            raise TemporalLagUnavailable("no sweeps in this dataset; download sweeps/")

    src = NoLag()
    with pytest.warns(UserWarning, match="skipping noise setting camera_lag_s2"):
        m = run_robustness(
            JitterPredictor(src),
            _cfg(),
            [parse_noise("clean"), parse_noise("temporal:2")],
            torch.device("cpu"),
            progress=False,
            dataset_fn=lambda c: DetectionDataset(src, corruption=c),
        )
    assert "download sweeps" in m["skipped"]["camera_lag_s2"]
    assert m["temporal"] == {}


def test_rce_definition():
    assert rce(0.5, 0.4) == pytest.approx(0.2)
    assert math.isnan(rce(0.0, 0.0))


def test_first_sample_selects_a_slice_and_is_checked():
    # eval.first_sample=2 with max_samples=3: exactly samples s2, s3, s4 are predicted.
    src = FakeSource()
    inner = JitterPredictor(src)
    seen = []

    def predictor(batch):
        seen.extend(m["token"] for m in batch.meta)
        return inner(batch)

    cfg = _cfg()

    def run(first):
        cfg.eval.max_samples, cfg.eval.first_sample = 3, first
        dataset_fn = lambda corruption: DetectionDataset(src, corruption=corruption)  # noqa: E731
        return run_robustness(
            predictor, cfg, [parse_noise("clean")], torch.device("cpu"), progress=False, dataset_fn=dataset_fn
        )

    metrics = run(2)
    assert seen == ["s2", "s3", "s4"] and metrics["clean"]["num_samples"] == 3
    with pytest.raises(ValueError, match="eval.first_sample=6 is outside the 6 samples"):
        run(6)
