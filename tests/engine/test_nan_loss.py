"""A non-finite loss stops training with a ``FloatingPointError`` naming the step and every loss
term; the last good checkpoint stays as it was and still loads."""

from __future__ import annotations

import math

import pytest
import torch
from ca_run_helpers import TINY

import contrastalign.models.detector as detector
from contrastalign.cli.train import train
from contrastalign.config.compose import compose_config
from contrastalign.engine.checkpoint import load_checkpoint

NAN_AT = 3  # checkpoints every 2 steps: last.pt holds step 2 when step 3 fails


@pytest.fixture
def nan_at_step(monkeypatch):
    """Patch the detector so the NAN_AT-th training forward returns a NaN in one loss term;
    yields the loss names seen in the good steps and the poisoned term."""
    original = detector.FusionDetector.forward
    seen: dict = {"calls": 0, "names": None, "poisoned": None}

    def forward(self, batch):
        out = original(self, batch)
        if self.training:
            seen["calls"] += 1
            seen["names"] = sorted(out)
            if seen["calls"] == NAN_AT:
                name = seen["names"][-1]
                out = dict(out)
                out[name] = out[name] * float("nan")
                seen["poisoned"] = name
        return out

    monkeypatch.setattr(detector.FusionDetector, "forward", forward)
    return seen


def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path, nan_at_step):
    overrides = [
        *TINY,
        "trainer.max_steps=6",
        "trainer.checkpoint_every=2",
        "trainer.progress=false",
        "logger.rerun=false",
    ]
    cfg = compose_config(overrides)
    with pytest.raises(FloatingPointError) as e:
        train(cfg, out_dir=tmp_path, task_overrides=overrides)
    msg = str(e.value)
    assert f"at step {NAN_AT}:" in msg
    for name in nan_at_step["names"]:
        assert f"{name}=" in msg, f"loss term {name} missing from: {msg}"
    assert f"{nan_at_step['poisoned']}=nan" in msg
    assert "last good checkpoint is kept" in msg

    ckpt = tmp_path / "checkpoints" / "last.pt"
    state = load_checkpoint(ckpt)
    assert state["step"] == NAN_AT - 1, "last.pt was overwritten after the failure"
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
    assert sorted(p.name for p in ckpt.parent.iterdir()) == ["last.pt"]
    assert not (tmp_path / "metrics.json").exists()
    # The TensorBoard writer was closed on the way out: the good steps' losses are readable.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    steps = [ev.step for ev in acc.Scalars("train/loss")]
    assert steps == list(range(1, NAN_AT)) and all(
        math.isfinite(ev.value) for ev in acc.Scalars("train/loss")
    )
