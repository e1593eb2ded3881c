"""Hooks on a toy trainer: evaluation leaves the training trajectory untouched and keeps best.pt;
checkpoints at the right steps and never after a failure; logged scalars; plain progress lines
when the output is not a terminal."""

from __future__ import annotations

import io
import random

import numpy as np
import pytest
import torch

from contrastalign.engine.checkpoint import load_checkpoint
from contrastalign.engine.hooks import CheckpointHook, EvalHook, LoggingHook, ProgressHook
from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.engine.trainer import ResumableSampler, Trainer


class _Batch:
    def __init__(self, x):
        self.x = x
        self.batch_size = len(x)

    def to(self, device, non_blocking=False):
        return self


class _Data(torch.utils.data.Dataset):
    def __len__(self):
        return 12

    def __getitem__(self, i):
        return torch.linspace(-1, 1, 4) * (i + 1) / 12


class _Toy(torch.nn.Module):
    def __init__(self, nan_at=None):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Dropout(0.5), torch.nn.Linear(8, 1))
        self.calls, self.nan_at = 0, nan_at

    def forward(self, batch):
        self.calls += 1
        y = self.net(batch.x)
        loss = (y - 1).pow(2).mean()
        if self.calls == self.nan_at:
            loss = loss * float("inf")
        return {"mse": loss, "reg": 1e-3 * y.abs().mean()}


def _trainer(hooks, max_steps=6, nan_at=None, logger=None):
    torch.manual_seed(0)
    model = _Toy(nan_at)
    opt = build_optimizer(model, 1e-2, 0.01)
    kw = {"batch_size": 2, "num_workers": 0, "collate_fn": lambda xs: _Batch(torch.stack(xs))}
    sampler = ResumableSampler(_Data(), 1, 0, shuffle=True, seed=1)
    return Trainer(
        model,
        opt,
        build_scheduler(opt, 1e-2, max_steps),
        _Data(),
        sampler,
        kw,
        max_steps,
        hooks=hooks,
        logger=logger,
    )


def _greedy_eval(scores):
    """An eval_fn that returns scripted mAPs and draws from every global RNG, as a real
    evaluation does (DataLoader seeds, NumPy noise draws)."""
    it = iter(scores)

    def fn():
        torch.rand(10)
        np.random.rand(10)
        random.random()
        return {"mAP": next(it), "NDS": 0.0}

    return fn


def test_evaluation_does_not_change_training(tmp_path):
    plain = _trainer([])
    plain.train()
    hook = EvalHook(2, _greedy_eval([0.1, 0.3, 0.2]), tmp_path / "best.pt")
    evaluated = _trainer([hook])
    evaluated.train()
    for k, v in plain.model.state_dict().items():
        assert torch.equal(evaluated.model.state_dict()[k], v), k
    assert evaluated.model.training, "the hook must put the model back in train mode"


def test_best_checkpoint_follows_the_highest_map(tmp_path):
    ev = EvalHook(2, _greedy_eval([0.1, 0.3, 0.2]), tmp_path / "best.pt")
    t = _trainer([ev, CheckpointHook(tmp_path, 4)])
    t.train()
    best = load_checkpoint(tmp_path / "best.pt")
    assert best["step"] == 4 and best["hooks"]["EvalHook"]["best"] == 0.3
    assert [s for s, _ in ev.history] == [2, 4, 6]
    # EvalHook runs before CheckpointHook: the step-4 checkpoint already knows its best mAP.
    last = load_checkpoint(tmp_path / "last.pt")
    assert last["step"] == 6 and last["hooks"]["EvalHook"]["best"] == 0.3


def test_checkpoint_steps_and_no_save_after_failure(tmp_path):
    saved = []

    class Spy(CheckpointHook):
        def after_step(self):
            before = (self.directory / "last.pt").exists() and load_checkpoint(self.directory / "last.pt")[
                "step"
            ]
            super().after_step()
            now = (
                load_checkpoint(self.directory / "last.pt")["step"]
                if (self.directory / "last.pt").exists()
                else 0
            )
            if now != before:
                saved.append(now)

    t = _trainer([Spy(tmp_path, 2)], max_steps=5, nan_at=4)
    with pytest.raises(FloatingPointError, match=r"at step 4: mse=inf, reg="):
        t.train()
    assert saved == [2] and load_checkpoint(tmp_path / "last.pt")["step"] == 2

    ok = _trainer([CheckpointHook(tmp_path / "ok", 2)], max_steps=5)
    ok.train()
    assert load_checkpoint(tmp_path / "ok" / "last.pt")["step"] == 5  # the final save


class _Recorder:
    def __init__(self):
        self.rows = []

    def log_scalars(self, scalars, step):
        self.rows.append((step, dict(scalars)))


def test_logging_hook_scalars():
    rec = _Recorder()
    t = _trainer([LoggingHook(2)], max_steps=6, logger=rec)
    t.train()
    assert [s for s, _ in rec.rows] == [2, 4, 6]
    for _, row in rec.rows:
        assert {"train/mse", "train/reg", "train/loss", "train/lr", "train/samples_per_s"} <= set(row)
        assert row["train/loss"] == pytest.approx(row["train/mse"] + row["train/reg"], rel=1e-6)
        assert row["train/samples_per_s"] > 0 and 0 <= row["train/overhead_fraction"] <= 1
    # lr as logged after step s is the schedule's value for step s+1.
    sched_lrs = []
    torch.manual_seed(0)
    opt = build_optimizer(_Toy(), 1e-2, 0.01)
    sch = build_scheduler(opt, 1e-2, 6)
    for _ in range(6):
        opt.step()
        sch.step()
        sched_lrs.append(opt.param_groups[0]["lr"])
    assert [row["train/lr"] for _, row in rec.rows] == pytest.approx(
        [sched_lrs[1], sched_lrs[3], sched_lrs[5]]
    )


def test_progress_prints_plain_lines_when_not_a_terminal():
    stream = io.StringIO()
    t = _trainer([ProgressHook(stream=stream, lines=3)], max_steps=6)
    t.train()
    lines = stream.getvalue().splitlines()
    assert [ln.split()[2] for ln in lines] == ["2/6", "4/6", "6/6"]
    assert "\r" not in stream.getvalue() and all("loss" in ln and "samples/s" in ln for ln in lines)

    quiet = io.StringIO()
    _trainer([ProgressHook(disable=True, stream=quiet)], max_steps=2).train()
    assert quiet.getvalue() == ""
