"""The BEVFusion baseline can fit a handful of samples: the end-to-end check that every part learns.

``fusion=concat`` + ``head=transfusion`` at the demo preset is trained on the first 4 samples of
the synthetic train split (un-augmented, one batch of all 4) and scored on the same samples with
the nuScenes metric of ``evaluation/metrics.py``. With AdamW lr 2e-3, one-cycle pct_start 0.2 and
grad clip 35, the mAP over the present classes was 0.86 at 50 steps, 0.90 at 150 and 0.92 at 300
(the lead, LSS view transform, ~1.3 s per step). With DepthLSS, the demo default since, it was
0.87 at 50 and 0.93 at 100 (2.9 s per step on 1 thread). That makes minutes of CPU, so this test
is marked slow. docs/benchmarks.md ("Tests that measure time") has the timings.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from contrastalign.classes import CLASSES
from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_source
from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions, evaluate
from contrastalign.models.detector import build_detector

NUM_SAMPLES = 4
# The recipe the lead measured: a higher lr than the paper's 1e-3 (one batch, nothing to generalise
# to) and a short warm-up.
LR = 2e-3
WEIGHT_DECAY = 0.01
PCT_START = 0.2
GRAD_CLIP = 35.0  # BEVFusion
MAX_STEPS = 400
EVAL_EVERY = 50
TARGET_MAP = 0.9


def present_class_map(model, batch, ground_truth) -> tuple[float, dict[str, float]]:
    """Mean AP over the classes with evaluated GT in these samples, and the AP of each of them.

    The devkit's mAP averages over all 10 classes and gives a class without GT AP 0, so on 4
    samples it is capped by the classes they happen to contain; the mean over the present classes
    is the number that can reach 1 when every object is found.
    """
    model.eval()
    with torch.no_grad():
        detections, _ = model(batch)
    model.train()
    predictions = {}
    for meta, det in zip(batch.meta, detections, strict=True):
        d = det.numpy()
        predictions[meta["token"]] = SamplePredictions(
            boxes=d["boxes"], scores=d["scores"], labels=d["labels"]
        )
    result = evaluate(ground_truth, predictions)
    present = {c: result.mean_ap_per_class[c] for c in CLASSES if result.num_gt[c] > 0}
    return float(np.mean(list(present.values()))), present


@pytest.mark.slow
def test_concat_transfusion_overfits_four_samples():
    """concat + TransFusion reaches mAP >= 0.9 (mean over the classes with GT) on the 4 samples it
    trains on, within 400 steps, evaluated every 50 steps."""
    torch.manual_seed(0)
    cfg = compose_config(["fusion=concat", "head=transfusion"])
    source = build_source(cfg.data, "train")
    samples = [source[i] for i in range(NUM_SAMPLES)]
    ground_truth = {s.token: SampleGroundTruth.from_sample(s) for s in samples}
    assert len(ground_truth) == NUM_SAMPLES, "the first 4 train samples must have distinct tokens"
    batch = collate(samples)

    model = build_detector(cfg)
    model.train()
    optimizer = build_optimizer(model, lr=LR, weight_decay=WEIGHT_DECAY)
    scheduler = build_scheduler(optimizer, max_lr=LR, total_steps=MAX_STEPS, pct_start=PCT_START)

    history: list[tuple[int, float, float, dict[str, float]]] = []
    start = time.perf_counter()
    for step in range(1, MAX_STEPS + 1):
        losses = model(batch)
        total = sum(losses.values())
        assert torch.isfinite(total), f"non-finite loss at step {step}: {losses}"
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP)
        optimizer.step()
        scheduler.step()
        if step % EVAL_EVERY == 0:
            score, per_class = present_class_map(model, batch, ground_truth)
            history.append((step, float(total.detach()), score, per_class))
            if score >= TARGET_MAP:
                break

    elapsed = time.perf_counter() - start
    lines = "\n".join(
        f"  step {s:4d}: loss {loss:.3f}, mAP(present) {m:.3f}, "
        + ", ".join(f"{c} {ap:.2f}" for c, ap in per_class.items())
        for s, loss, m, per_class in history
    )
    print(f"overfit history ({elapsed:.0f} s, {elapsed / max(1, history[-1][0]):.2f} s/step):\n{lines}")
    assert history[-1][2] >= TARGET_MAP, (
        f"concat + transfusion did not reach mAP(present classes) >= {TARGET_MAP} on {NUM_SAMPLES} "
        f"training samples within {MAX_STEPS} steps:\n{lines}"
    )
