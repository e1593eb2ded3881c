"""Resume continues exactly: a run killed (SIGKILL) mid-epoch and resumed ends with the same
weights as an uninterrupted run; the sample order, augmentation, worker seeds, dropout and the
schedule all continue. Also the in-process trainer with a toy model, and refused resumes."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from ca_run_helpers import TINY, TRAINED_ARGS, bin_path, describe, run_cli, subprocess_env

from contrastalign.engine.checkpoint import CheckpointError, load_checkpoint
from contrastalign.engine.hooks import CheckpointHook
from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.engine.trainer import ResumableSampler, Trainer

# --------------------------------------------------------------------------- CLI, SIGKILL

N = 3  # kill after step N of 2N; steps_per_epoch = 8 // 2 = 4, so step 3 is mid-epoch 0.
RESUME_ARGS = [
    *TINY,
    "trainer.deterministic=true",
    f"trainer.max_steps={2 * N}",
    f"trainer.checkpoint_every={N}",
    # Exercise every random stream a resume must continue: dropout in the TransFusion decoder
    # (0 in the demo preset), a data worker process and an evaluation (which draws from the
    # global RNG) at the checkpoint step.
    "head.dropout=0.1",
    "trainer.num_workers=1",
    f"trainer.eval_every={N}",
    "trainer.eval_samples=2",
    "eval.max_samples=2",
    "trainer.progress=false",
    "logger=none",
]


def _kill_after_checkpoint(run_dir: Path, timeout: float = 240) -> None:
    ckpt = run_dir / "checkpoints" / "last.pt"
    proc = subprocess.Popen(
        [bin_path("contrastalign-train"), *RESUME_ARGS, f"hydra.run.dir={run_dir}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=subprocess_env(),
        start_new_session=True,  # its own process group: the kill also takes the data worker
    )
    t0 = time.monotonic()
    try:
        # The trainer renames a finished temp file to last.pt, so existence means complete.
        while not ckpt.exists():
            if proc.poll() is not None:
                pytest.fail(f"training exited ({proc.returncode}) before step {N}:\n{proc.stdout.read()}")
            if time.monotonic() - t0 > timeout:
                pytest.fail(f"no checkpoint after {timeout} s")
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert load_checkpoint(ckpt)["step"] == N, "the kill landed after the run finished; nothing to resume"


@pytest.mark.slow  # three training processes: ~35 s on the shared 2-core machine
def test_sigkill_mid_epoch_then_resume_matches_uninterrupted(tmp_path):
    # The uninterrupted reference runs alongside (each process uses one thread).
    straight_dir = tmp_path / "straight"
    straight = subprocess.Popen(
        [bin_path("contrastalign-train"), *RESUME_ARGS, f"hydra.run.dir={straight_dir}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=subprocess_env(),
    )
    try:
        killed = tmp_path / "killed"
        _kill_after_checkpoint(killed)
        assert not list((killed / "checkpoints").glob(".*tmp")), "a temp checkpoint was left behind"
        resumed = run_cli(
            "contrastalign-train", [*RESUME_ARGS, "trainer.resume=auto", f"hydra.run.dir={killed}"]
        )
        assert resumed.returncode == 0, describe(resumed)
        out, _ = straight.communicate(timeout=300)
        assert straight.returncode == 0, out[-4000:]
    finally:
        if straight.poll() is None:
            straight.kill()
            straight.communicate()

    a = load_checkpoint(killed / "checkpoints" / "last.pt")
    b = load_checkpoint(straight_dir / "checkpoints" / "last.pt")
    assert a["step"] == b["step"] == 2 * N
    assert a["model"].keys() == b["model"].keys()
    worst = max(float((a["model"][k].double() - b["model"][k].double()).abs().max()) for k in a["model"])
    assert worst <= 1e-6, f"resumed weights differ from the uninterrupted run by {worst:.3g}"
    assert a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"] == 2 * N
    assert a["optimizer"]["param_groups"][0]["lr"] == pytest.approx(b["optimizer"]["param_groups"][0]["lr"])
    ea, eb = a["hooks"]["EvalHook"], b["hooks"]["EvalHook"]
    assert [s for s, _ in ea["history"]] == [s for s, _ in eb["history"]] == [N, 2 * N]
    assert ea["history"] == eb["history"]


# --------------------------------------------------------------------------- in-process toy trainer


class _Batch:
    def __init__(self, x, idx):
        self.x, self.idx = x, idx
        self.batch_size = len(idx)

    def to(self, device, non_blocking=False):
        return _Batch(self.x.to(device), self.idx)


def _collate(items):
    return _Batch(torch.stack([x for x, _ in items]), [i for _, i in items])


class _Data(torch.utils.data.Dataset):
    """Item i in epoch e: features plus "augmentation" noise drawn, as data/dataset.py does, from
    a generator seeded by (epoch, index) (so the epoch must reach the worker processes), and the
    index (so the order can be recorded)."""

    def __init__(self, n):
        self.n, self.epoch = n, 0

    def __len__(self):
        return self.n

    def set_epoch(self, e):
        self.epoch = e

    def __getitem__(self, i):
        base = torch.arange(4, dtype=torch.float32) * (i + 1) / self.n
        g = torch.Generator().manual_seed(1000 * self.epoch + i)
        return base + 0.01 * torch.randn(4, generator=g), i


class _Toy(torch.nn.Module):
    def __init__(self, log):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Dropout(0.3), torch.nn.Linear(16, 1))
        self.log = log

    def forward(self, batch):
        self.log.append(list(batch.idx))
        return {"mse": (self.net(batch.x) - 1).pow(2).mean(), "l1": 0.1 * self.net(batch.x).abs().mean()}


def _toy_trainer(ckpt_dir, max_steps, num_workers, log, every=0):
    torch.manual_seed(0)
    model = _Toy(log)
    opt = build_optimizer(model, 1e-2, 0.01)
    sched = build_scheduler(opt, 1e-2, max_steps)
    data = _Data(10)
    sampler = ResumableSampler(data, 1, 0, shuffle=True, seed=5)
    kw = {"batch_size": 3, "num_workers": num_workers, "collate_fn": _collate}
    hooks = [CheckpointHook(ckpt_dir, every)]
    return Trainer(model, opt, sched, data, sampler, kw, max_steps=max_steps, hooks=hooks)


@pytest.mark.parametrize("num_workers", [0, 1])
@pytest.mark.parametrize("stop", [2, 3, 4])  # steps_per_epoch = 10 // 3 = 3: mid-epoch, boundary, next
def test_toy_resume_is_exact(tmp_path, num_workers, stop):
    total = 8
    log_a: list = []
    a = _toy_trainer(tmp_path / "a", total, num_workers, log_a)
    a.train()

    log_b: list = []
    b = _toy_trainer(tmp_path / "b", total, num_workers, log_b, every=stop)
    b.max_steps = stop  # stop early as a kill would; the schedule keeps total steps
    b.train()
    assert load_checkpoint(tmp_path / "b" / "last.pt")["step"] == stop
    # Disturb every RNG between the runs: the resume must restore them.
    torch.rand(100)
    log_c: list = []
    c = _toy_trainer(tmp_path / "c", total, num_workers, log_c)
    c.resume(tmp_path / "b" / "last.pt")
    assert c.step == stop
    c.train()

    assert log_b + log_c == log_a, "the resumed run saw other samples or another order"
    for k, v in a.model.state_dict().items():
        torch.testing.assert_close(c.model.state_dict()[k], v, rtol=0, atol=1e-7)
    assert c.scheduler.last_epoch == a.scheduler.last_epoch == total


def test_toy_epochs_cover_the_data_once(tmp_path):
    log: list = []
    t = _toy_trainer(tmp_path, 6, 0, log)
    t.train()
    # 10 samples, batch 3, drop_last: each epoch is 3 batches of distinct indices.
    for e in range(2):
        seen = [i for b in log[3 * e : 3 * e + 3] for i in b]
        assert len(seen) == len(set(seen)) == 9
    assert log[:3] != log[3:], "two epochs had the same order"


# --------------------------------------------------------------------------- refused resumes


def test_resume_with_changed_model_config_lists_keys(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    second = tmp_path / "second"
    args = [*TRAINED_ARGS, f"trainer.resume={ckpt}", "fusion.out_channels=48", "trainer.lr=0.002"]
    r = run_cli("contrastalign-train", [*args, f"hydra.run.dir={second}"])
    assert r.returncode != 0
    assert "cannot resume" in r.stderr and str(ckpt) in r.stderr, describe(r)
    assert "fusion.out_channels (64 -> 48)" in r.stderr, describe(r)
    # The lr would be silently replaced by the checkpoint's optimiser state: refused too.
    assert "trainer.lr (0.003 -> 0.002)" in r.stderr, describe(r)
    assert "fusion.out_channels" in r.stderr and r.stderr.count("->") == 2, "only the changed keys are listed"
    # Refused before any logger or checkpoint wrote into the new run directory.
    assert not (second / "checkpoints").exists()
    assert not (second / "tb").exists() and not (second / "recording.rrd").exists()
    assert not (second / "metrics.json").exists()


def test_resume_from_missing_checkpoint_is_an_error(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="does not exist"):
        _toy_trainer(tmp_path, 2, 0, []).resume(missing)


def _draws():
    return torch.rand(4)


def _rng_after(seed):
    torch.manual_seed(seed)
    from contrastalign.engine.checkpoint import rng_state

    return rng_state()


def test_each_rank_restores_its_own_rng_stream(tmp_path):
    from contrastalign.engine.distributed import DistInfo

    per_rank = [_rng_after(10), _rng_after(11)]
    expected = []
    for s in (10, 11):
        torch.manual_seed(s)
        expected.append(_draws())
    t = _toy_trainer(tmp_path, 2, 0, [])
    state = {"rng": per_rank[0], "rng_per_rank": per_rank}
    for rank in (0, 1):
        # Only the rank bookkeeping matters here; no process group is needed.
        t.dist = DistInfo(rank=rank, world_size=2)
        t._restore_rng(state, "x.pt")
        torch.testing.assert_close(_draws(), expected[rank], rtol=0, atol=0)


def test_other_world_size_warns_and_gives_distinct_streams(tmp_path):
    from contrastalign.engine.distributed import DistInfo

    state = {"rng": _rng_after(10), "rng_per_rank": [_rng_after(10)]}
    t = _toy_trainer(tmp_path, 2, 0, [])
    draws = []
    for rank in (0, 1):
        t.dist = DistInfo(rank=rank, world_size=2)
        with pytest.warns(UserWarning, match="written by a 1-rank run and this run has 2"):
            t._restore_rng(state, "x.pt")
        draws.append(_draws())
    assert not torch.equal(draws[0], draws[1])
    t.dist = DistInfo(rank=1, world_size=2)
    with pytest.warns(UserWarning):
        t._restore_rng(state, "x.pt")
    torch.testing.assert_close(_draws(), draws[1], rtol=0, atol=0)  # reproducible per rank
