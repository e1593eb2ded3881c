"""Training faults: the run stops with a clear error, the last good checkpoint is intact and
loads, and resuming continues.

Already covered elsewhere (listed in docs/reliability.md): a NaN loss
(``tests/engine/test_nan_loss.py``), a crash between a checkpoint's write and its rename at the
``save_checkpoint`` level and truncated files (``tests/engine/test_checkpoint.py``), SIGKILL
mid-epoch then an exact resume (``tests/engine/test_resume.py``, slow), a resume with a changed
model config through the CLI (same file) and unwritable output directories
(``tests/cli/test_train_cli.py``).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import namedtuple
from pathlib import Path

import pytest
import torch
from ca_run_helpers import TINY, describe, run_cli, subprocess_env

import contrastalign.engine.trainer as trainer_module
from contrastalign.cli.train import train
from contrastalign.config.compose import compose_config
from contrastalign.engine.checkpoint import CheckpointError, load_checkpoint
from contrastalign.engine.hooks import CheckpointHook
from contrastalign.engine.optim import build_optimizer, build_scheduler
from contrastalign.engine.run import check_output_dir, loader_kwargs, resume_config_diff
from contrastalign.engine.trainer import ResumableSampler, Trainer, check_resumable

HERE = Path(__file__).resolve().parent
FAST = [*TINY, "trainer.progress=false", "logger=none"]
DiskUsage = namedtuple("DiskUsage", "total used free")


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) if root.exists() else []


def _not_hydras(root: Path) -> list[str]:
    return [f for f in _files(root) if not f.startswith(".hydra/") and f != "train.log"]


def _temp_files(ckpt_dir: Path) -> list[str]:
    return sorted(p.name for p in ckpt_dir.glob(".*.tmp"))


# ----------------------------------------------------------------------------- crash inside a save
@pytest.fixture
def interrupt_second_save(monkeypatch):
    """The second checkpoint write is interrupted (Ctrl-C) after the new file is complete and
    before it replaces the old one."""
    original = trainer_module.save_checkpoint
    calls = {"n": 0}

    def interrupt(tmp):
        assert tmp.is_file() and tmp.stat().st_size > 0  # the new checkpoint was fully written
        raise KeyboardInterrupt

    def save(state, path, _before_rename=None):
        calls["n"] += 1
        return original(state, path, _before_rename=interrupt if calls["n"] == 2 else _before_rename)

    monkeypatch.setattr(trainer_module, "save_checkpoint", save)
    return calls


def test_interrupted_checkpoint_write_keeps_the_previous_one_and_resumes(
    tmp_path, interrupt_second_save, monkeypatch
):
    overrides = [*FAST, "trainer.max_steps=6", "trainer.checkpoint_every=2", "eval.max_samples=2"]
    with pytest.raises(KeyboardInterrupt):
        train(compose_config(overrides), out_dir=tmp_path, task_overrides=overrides)
    ckpt = tmp_path / "checkpoints" / "last.pt"
    state = load_checkpoint(ckpt)
    assert state["step"] == 2, "the interrupted write (step 4) must not replace last.pt (step 2)"
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
    assert _temp_files(ckpt.parent) == [], "the interrupted write left its temp file"
    assert not (tmp_path / "metrics.json").exists()

    monkeypatch.undo()
    resumed = [*overrides, "trainer.resume=auto"]
    metrics = train(compose_config(resumed), out_dir=tmp_path, task_overrides=resumed)
    assert metrics["run"]["steps"] == 6 and load_checkpoint(ckpt)["step"] == 6


def _cli_fault(
    fault: str, at: int, args: list[str], timeout: float = 240
) -> tuple[subprocess.CompletedProcess, float]:
    env = subprocess_env()
    env.update(CONTRASTALIGN_TEST_FAULT=fault, CONTRASTALIGN_TEST_FAULT_AT=str(at))
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, str(HERE / "fault_entry.py"), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        start_new_session=True,
    )
    return r, time.monotonic() - t0


KILL_ARGS = [
    *FAST,
    "trainer.num_workers=0",
    "trainer.max_steps=6",
    "trainer.checkpoint_every=2",
    "eval.max_samples=2",
]


@pytest.fixture
def killed_in_rename(tmp_path):
    """A real SIGKILL of ``contrastalign-train`` between the second checkpoint's fsync and its rename."""
    run_dir = tmp_path / "run"
    r, _ = _cli_fault("kill_before_rename", 2, [*KILL_ARGS, f"hydra.run.dir={run_dir}"])
    assert r.returncode == -signal.SIGKILL, describe(r)
    return run_dir


@pytest.mark.slow  # two training processes: ~15 s on the shared 2-core machine
def test_sigkill_between_write_and_rename_keeps_the_previous_checkpoint(killed_in_rename):
    ckpt = killed_in_rename / "checkpoints" / "last.pt"
    assert load_checkpoint(ckpt)["step"] == 2
    # The killed process could not remove its complete-but-unrenamed file.
    (stale,) = _temp_files(ckpt.parent)
    assert stale.startswith(".last.pt.")
    r = run_cli(
        "contrastalign-train", [*KILL_ARGS, "trainer.resume=auto", f"hydra.run.dir={killed_in_rename}"]
    )
    assert r.returncode == 0, describe(r)
    assert load_checkpoint(ckpt)["step"] == 6
    assert (killed_in_rename / "metrics.json").is_file()


@pytest.mark.slow
def test_stale_temp_file_of_a_killed_write_is_cleaned_up(killed_in_rename):
    r = run_cli(
        "contrastalign-train", [*KILL_ARGS, "trainer.resume=auto", f"hydra.run.dir={killed_in_rename}"]
    )
    assert r.returncode == 0, describe(r)
    assert _temp_files(killed_in_rename / "checkpoints") == []


# ----------------------------------------------------------------------------- resume compatibility
@pytest.mark.parametrize(
    "change, keys",
    [
        ("fusion=lidar_only", ["fusion._target_"]),
        ("fusion.out_channels=48", ["fusion.out_channels"]),
        ("head=centerpoint", ["head._target_"]),
        ("grid.xbound=[-51.2,51.2,0.8]", ["grid.xbound"]),
        ("trainer.lr=0.002", ["trainer.lr"]),
        ("trainer.batch_size=4", ["trainer.batch_size"]),
        ("seed=1", ["seed"]),
        ("trainer.max_steps=50", ["trainer.max_steps"]),
    ],
)
def test_resume_with_incompatible_config_lists_the_keys(change, keys):
    saved = compose_config(FAST)
    now = compose_config([*FAST, change])
    from omegaconf import OmegaConf

    state = {"config": OmegaConf.to_yaml(saved, resolve=True)}
    with pytest.raises(CheckpointError) as e:
        check_resumable("ckpt/last.pt", state, lambda y: resume_config_diff(y, now))
    msg = str(e.value)
    assert msg.startswith("cannot resume from ckpt/last.pt: its config differs")
    for key in keys:
        assert f"{key} (" in msg, msg
    assert "resume with the original config or start a new run" in msg


@pytest.mark.parametrize(
    "change",
    ["eval.max_samples=2", "trainer.checkpoint_every=5", "logger=none", "trainer.num_workers=0", "k=5"],
)
def test_resume_accepts_changes_that_leave_model_and_trajectory_alone(change):
    from omegaconf import OmegaConf

    saved = OmegaConf.to_yaml(compose_config([*TINY, "logger=default"]), resolve=True)
    assert resume_config_diff(saved, compose_config([*TINY, "logger=default", change])) == []


# ----------------------------------------------------------------------------- unwritable output
def test_uncreatable_sweep_dir_fails_before_any_job_with_a_message(tmp_path):
    blocker = tmp_path / "somefile"
    blocker.write_text("not a directory")
    r = run_cli(
        "contrastalign-train",
        ["-m", "fusion=concat", *FAST, "trainer.max_steps=1", f"hydra.sweep.dir={blocker}/sweep"],
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 1, describe(r)
    assert f"output directory {blocker}/sweep cannot be created" in r.stderr, describe(r)
    assert "Traceback" not in r.stderr, describe(r)


# ----------------------------------------------------------------------------- full disk
def test_nearly_full_disk_is_refused_before_anything_is_built(tmp_path, monkeypatch):
    monkeypatch.setattr(
        shutil, "disk_usage", lambda p: DiskUsage(10 * 2**30, 10 * 2**30 - 5 * 2**20, 5 * 2**20)
    )
    built = []
    monkeypatch.setattr("contrastalign.models.detector.build_detector", lambda cfg: built.append(cfg))
    overrides = [*FAST, "trainer.max_steps=2"]
    with pytest.raises(OSError) as e:
        train(compose_config(overrides), out_dir=tmp_path / "run", task_overrides=overrides)
    assert str(e.value) == (
        f"output directory {tmp_path / 'run'} has only 5 MiB free (need at least 200 MiB for checkpoints "
        "and logs); free space or choose another hydra.run.dir"
    )
    assert built == [] and _files(tmp_path) == [], "nothing may be built or written before the check"


def test_really_full_disk_exits_with_the_message_and_writes_only_hydras_files(tmpfs):
    disk = tmpfs(1 * 2**20)  # 1 MiB: Hydra's own files fit, checkpoints would not
    run_dir = disk / "run"
    r = run_cli(
        "contrastalign-train", [*FAST, "trainer.max_steps=2", f"hydra.run.dir={run_dir}"], timeout=120
    )
    assert r.returncode == 1, describe(r)
    assert f"contrastalign-train: error: output directory {run_dir} has only" in r.stderr, describe(r)
    assert "MiB free (need at least 200 MiB" in r.stderr and "Traceback" not in r.stderr
    assert _not_hydras(run_dir) == []


@pytest.fixture
def disk_fills_after_first_checkpoint(tmpfs, monkeypatch):
    """A 48 MiB tmpfs that another writer fills up right after the first checkpoint (13 MB at
    the tiny size) is written; the start-up free-space check is told there is room."""
    disk = tmpfs(48 * 2**20)
    real_usage = shutil.disk_usage
    monkeypatch.setattr(
        shutil,
        "disk_usage",
        lambda p: DiskUsage(2**40, 0, 2**40) if str(p).startswith(str(disk)) else real_usage(p),
    )
    original = trainer_module.save_checkpoint
    calls = {"n": 0}

    def save(state, path, _before_rename=None):
        out = original(state, path, _before_rename=_before_rename)
        calls["n"] += 1
        if calls["n"] == 1:
            with open(disk / "filler", "wb", buffering=0) as f:
                try:
                    while True:
                        f.write(b"\0" * 2**20)
                except OSError as e:
                    assert e.errno == errno.ENOSPC
        return out

    monkeypatch.setattr(trainer_module, "save_checkpoint", save)
    overrides = [*FAST, "trainer.max_steps=6", "trainer.checkpoint_every=2", "eval.max_samples=2"]
    with pytest.raises(Exception) as e:
        train(compose_config(overrides), out_dir=disk / "run", task_overrides=overrides)
    return disk / "run", e.value


def test_disk_full_during_a_checkpoint_keeps_the_previous_one(disk_fills_after_first_checkpoint):
    run_dir, _ = disk_fills_after_first_checkpoint
    ckpt = run_dir / "checkpoints" / "last.pt"
    assert load_checkpoint(ckpt)["step"] == 2
    assert _temp_files(ckpt.parent) == [], "the failed write left a partial temp file"
    assert not (run_dir / "metrics.json").exists()


def test_disk_full_during_a_checkpoint_says_so(disk_fills_after_first_checkpoint):
    run_dir, err = disk_fills_after_first_checkpoint
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC, repr(err)
    assert str(run_dir / "checkpoints" / "last.pt") in str(err) and "previous checkpoint" in str(err)


def test_check_output_dir_probes_a_real_write(tmpfs):
    disk = tmpfs(64 * 2**10)  # 64 KiB, filled up: the 4 KiB probe itself fails
    with open(disk / "filler", "wb", buffering=0) as f:
        with pytest.raises(OSError):
            while True:
                f.write(b"\0" * 4096)
    with pytest.raises(OSError, match=r"is not writable \(No space left on device\)"):
        check_output_dir(disk / "run", min_free_bytes=0)


# ----------------------------------------------------------------------------- dead data workers
class _Toy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.net = torch.nn.Linear(4, 1)

    def forward(self, batch):
        return {"mse": (self.net(batch.x) - 1).pow(2).mean()}


class _ToyBatch:
    def __init__(self, x):
        self.x, self.batch_size = x, len(x)

    def to(self, device, non_blocking=False):
        return self


class _SuicidalData(torch.utils.data.Dataset):
    """Index ``die_at`` kills the worker process that loads it (never the main process)."""

    def __init__(self, n: int, die_at: int):
        self.n, self.die_at = n, die_at

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if i == self.die_at and torch.utils.data.get_worker_info() is not None:
            os.kill(os.getpid(), signal.SIGKILL)
        return torch.full((4,), float(i))


def _train_with_a_dying_worker(ckpt_dir: str) -> dict:
    """Train a toy model whose data worker dies at batch 4; what happened, as a JSON-able dict.
    Run in its own process (see the test)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = _Toy()
    opt = build_optimizer(model, 1e-2, 0.0)
    data = _SuicidalData(12, die_at=7)
    # The run's own DataLoader settings (timeout, prefetch) with one worker process.
    kw = loader_kwargs(2, 1, torch.device("cpu"))
    kw["collate_fn"] = lambda xs: _ToyBatch(torch.stack(xs))
    sampler = ResumableSampler(data, 1, 0, shuffle=False, seed=0)
    hooks = [CheckpointHook(ckpt_dir, 1)]
    t = Trainer(model, opt, build_scheduler(opt, 1e-2, 6), data, sampler, kw, 6, hooks=hooks)
    t0 = time.monotonic()
    try:
        t.train()
        error = None
    except RuntimeError as e:
        error = f"{type(e).__name__}: {e}"
    return {"error": error, "seconds": time.monotonic() - t0, "failed": t.failed, "step": t.step}


def test_a_killed_data_worker_fails_the_run_quickly(tmp_path):
    # In a child process: torch's SIGCHLD handler stays installed in the process that ran the
    # loader, and would raise the worker's death again at random points of later tests.
    code = (
        "import json, sys; import test_training_faults as m; "
        "print(json.dumps(m._train_with_a_dying_worker(sys.argv[1])))"
    )
    env = subprocess_env()
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(HERE.parent / "engine"), str(HERE.parent)])
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=180, env=env
    )
    assert r.returncode == 0, describe(r)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["error"] and re.search(
        r"RuntimeError: DataLoader worker \(pid\(?s?\)? \d+\).*(exited unexpectedly|killed by signal)",
        got["error"],
    ), got
    assert got["seconds"] < 60, "a dead worker must not wait for the 600 s loader timeout"
    assert got["failed"]
    # Samples 6-7 are batch 4. The loader learns of the death from SIGCHLD, which may interrupt
    # whichever earlier step is running: the last checkpoint is one of steps 1-3, and intact.
    assert 1 <= load_checkpoint(tmp_path / "last.pt")["step"] < 4


def test_a_killed_data_worker_ends_the_cli_run_with_its_error(tmp_path):
    run_dir = tmp_path / "run"
    # One worker per epoch loads the 8 training samples; the 7th kills it (batch 4 of epoch 0).
    args = [
        *FAST,
        "trainer.num_workers=1",
        "trainer.max_steps=6",
        "trainer.checkpoint_every=1",
        f"hydra.run.dir={run_dir}",
    ]
    r, seconds = _cli_fault("kill_worker", 7, args, timeout=180)
    assert r.returncode == 1, describe(r)
    assert seconds < 120, f"the run took {seconds:.0f} s to end after its data worker died"
    # One line, no traceback: what died, and the likely cause.
    assert re.search(
        r"error: a data-loading worker died \(DataLoader worker \(pid\(?s?\)? \d+\)", r.stderr
    ), describe(r)
    assert "Traceback" not in r.stderr, describe(r)
    assert "killed by signal: Killed" in r.stderr or "exited unexpectedly" in r.stderr, describe(r)
    # As above: the last checkpoint is from before the failing batch, and intact.
    assert 1 <= load_checkpoint(run_dir / "checkpoints" / "last.pt")["step"] < 4
    assert not (run_dir / "metrics.json").exists()


def test_a_connection_lost_mid_batch_reads_as_a_dead_worker():
    """A worker killed while its batch is in transit resets the socket the main process reads the
    tensor's file descriptor from; the trainer reports that as torch's dead-worker error."""
    from contrastalign.engine.trainer import _batches

    class _Loader:
        def __iter__(self):
            class _It:
                _workers = [type("W", (), {"pid": 4242})()]
                n = 0

                def __next__(self):
                    self.n += 1
                    if self.n == 3:
                        raise ConnectionResetError(104, "Connection reset by peer")
                    return self.n

            return _It()

    got = []
    with pytest.raises(
        RuntimeError, match=r"DataLoader worker \(pid\(s\) 4242\) exited unexpectedly.*ConnectionResetError"
    ):
        for b in _batches(_Loader()):
            got.append(b)
    assert got == [1, 2]
