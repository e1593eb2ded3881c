"""``ResumableSampler`` (properties against a brute-force model of an epoch) and the paper's
optimiser recipe (AdamW groups, one-cycle learning rates at hand-computed points)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.engine.trainer import ResumableSampler


def _shard(n, ws, rank, seed, epoch, start=0):
    s = ResumableSampler(range(n), ws, rank, shuffle=True, seed=seed)
    s.set_epoch(epoch)
    s.set_start(start)
    return s


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 40),
    ws=st.integers(1, 4),
    seed=st.integers(0, 1000),
    epoch=st.integers(0, 5),
    data=st.data(),
)
def test_sampler_shards_and_skips(n, ws, seed, epoch, data):
    per_rank = n // ws
    shards = [list(_shard(n, ws, r, seed, epoch)) for r in range(ws)]
    # drop_last: every rank gets n // ws distinct indices, no index on two ranks.
    assert all(len(s) == per_rank for s in shards)
    flat = [i for s in shards for i in s]
    assert len(set(flat)) == len(flat) and set(flat) <= set(range(n))
    # Starting part-way yields exactly the rest of the same epoch's order, and len() says so.
    rank = data.draw(st.integers(0, ws - 1))
    start = data.draw(st.integers(0, per_rank + 2))
    rest = _shard(n, ws, rank, seed, epoch, start)
    assert list(rest) == shards[rank][start:]
    assert len(rest) == len(shards[rank][start:])


def test_sampler_order_depends_on_seed_and_epoch():
    a = list(_shard(50, 1, 0, seed=0, epoch=0))
    assert a == list(_shard(50, 1, 0, seed=0, epoch=0))
    assert a != list(_shard(50, 1, 0, seed=0, epoch=1))
    assert a != list(_shard(50, 1, 0, seed=1, epoch=0))
    assert sorted(a) == list(range(50))


def test_adamw_groups_exclude_norms_and_biases_from_decay():
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.Linear(4, 2))
    opt = build_optimizer(model, lr=1e-3, weight_decay=0.01)
    assert isinstance(opt, torch.optim.AdamW)
    decay, no_decay = opt.param_groups
    assert decay["weight_decay"] == 0.01 and no_decay["weight_decay"] == 0.0
    assert {p.ndim for p in decay["params"]} == {2, 4}
    assert {p.ndim for p in no_decay["params"]} == {1}
    assert len(decay["params"]) + len(no_decay["params"]) == len(list(model.parameters()))


def test_one_cycle_at_hand_computed_points():
    # The paper: max lr 1e-3; the schedule: 40% warm-up from max/10, cosine down to max/10/1e3.
    max_lr, total = 1e-3, 100  # 40% of 100 steps: the warm-up ends exactly at step 39
    opt = build_optimizer(torch.nn.Linear(2, 2), max_lr, 0.01)
    sched = build_scheduler(opt, max_lr, total)
    lrs = []
    for _ in range(total):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(max_lr / 10)
    peak = 39  # OneCycleLR: the warm-up phase ends at step pct_start * total - 1
    assert max(lrs) == pytest.approx(max_lr) and lrs.index(max(lrs)) == peak
    assert lrs[-1] == pytest.approx(max_lr / 10 / 1e3, rel=1e-6)
    # Cosine warm-up from max/10 to max over steps 0..39, cosine decay to max/1e4 over 39..99.
    lo, hi, end = max_lr / 10, max_lr, max_lr / 10 / 1e3
    for i in (7, 13, 26):
        assert lrs[i] == pytest.approx(lo + (hi - lo) * (1 - math.cos(math.pi * i / peak)) / 2, rel=1e-9)
    for i in (50, 69, 90):
        frac = (i - peak) / (total - 1 - peak)
        assert lrs[i] == pytest.approx(end + (hi - end) * (1 + math.cos(math.pi * frac)) / 2, rel=1e-9)
    assert all(a <= b for a, b in zip(lrs[:peak], lrs[1 : peak + 1]))
    assert all(a >= b for a, b in zip(lrs[peak:], lrs[peak + 1 :]))
