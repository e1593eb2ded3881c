"""A plain training loop with a small hook protocol (detectron2's SimpleTrainer, Lightning-free).

``run_step`` is the whole loop body: fetch a batch, ``losses = model(batch)``, sum, check
finite, zero_grad, backward, clip, step. Everything else (checkpoints, evaluation, logging,
progress) is a hook. Steps, not epochs, are the unit; the epoch is derived from the step, and
the sampler skips what an interrupted epoch already consumed, so a resumed run continues
exactly where it stopped.

What makes a resume exact (tests/engine/test_resume.py checks it against an uninterrupted run):
- the sample order is a function of (seed, epoch) (``DistributedSampler``) and the first
  ``step % steps_per_epoch`` batches of the interrupted epoch are skipped;
- augmentation is a function of (seed, epoch, index) (``data/dataset.py``);
- the DataLoader's worker seeds come from a generator seeded by (seed, epoch, rank), not from
  the global RNG;
- each rank's torch/NumPy/Python RNG state (dropout, noise) is saved and restored per rank;
- model, optimiser and scheduler states are restored, and hooks' states by hook name.
"""

from __future__ import annotations

import random
import time
import warnings
from collections.abc import Iterable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.utils.data
from torch.nn.parallel import DistributedDataParallel

from contrastalign.data.workers import worker_context
from contrastalign.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from contrastalign.engine.distributed import DistInfo, all_gather_objects
from contrastalign.engine.hooks import Hook

__all__ = ["Trainer", "ResumableSampler", "StepTimer", "check_resumable"]


def check_resumable(path: str | Path, state: dict[str, Any], compat_check) -> None:
    """Raise ``CheckpointError`` listing the keys ``compat_check(checkpoint_config_yaml)`` reports."""
    if compat_check is None:
        return
    mismatched = compat_check(state.get("config", ""))
    if mismatched:
        raise CheckpointError(
            f"cannot resume from {path}: its config differs from this run's in keys that shape the model "
            f"or the run: {', '.join(mismatched)}; resume with the original config or start a new run"
        )


class ResumableSampler(torch.utils.data.DistributedSampler):
    """``DistributedSampler`` (seeded shuffle per epoch, sharded by rank) that can start part-way
    through an epoch: ``set_start(k)`` skips the first k indices of this rank's shard."""

    def __init__(
        self, dataset, num_replicas: int, rank: int, shuffle: bool, seed: int, drop_last: bool = True
    ):
        super().__init__(
            dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed, drop_last=drop_last
        )
        self.start = 0

    def set_start(self, start: int) -> None:
        self.start = int(start)

    def __iter__(self):
        indices = list(super().__iter__())
        return iter(indices[self.start :])

    def __len__(self) -> int:
        return max(0, self.num_samples - self.start)


class StepTimer:
    """Cumulative wall time of the loop (``total``), of which data wait (``data``) and compute
    (forward/backward/step, ``compute``); the rest is hooks and loader start-up."""

    def __init__(self):
        self.data = 0.0
        self.compute = 0.0
        self.total = 0.0

    def overhead_fraction(self) -> float:
        return 1.0 - self.compute / self.total if self.total > 0 else 0.0

    def reset(self) -> None:
        self.data = self.compute = self.total = 0.0


class Trainer:
    """Train ``model`` for ``max_steps`` optimiser steps.

    Args:
        model: returns a dict of named, weighted losses in train mode.
        optimizer, scheduler: stepped once per step.
        dataset, sampler, loader_kwargs: the training data; a fresh ``DataLoader`` is built each
            epoch (so worker processes see ``dataset.set_epoch``).
        max_steps: total optimiser steps.
        grad_clip: max gradient norm (BEVFusion: 35); 0 disables.
        autocast_dtype: None, or ``torch.bfloat16`` / ``torch.float16`` for autocast; fp16 also
            scales the loss with a ``torch.amp.GradScaler`` (its state is in the checkpoint).
        dist: the ``DistInfo`` of this process.
        config_yaml: the resolved config, stored in checkpoints.
        overrides: the run's Hydra overrides, stored in checkpoints as a record
            (``contrastalign-eval`` evaluates the stored ``config_yaml``).
        compat_check: ``(checkpoint_config_yaml) -> list of mismatched keys`` for resume.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        scheduler,
        dataset,
        sampler: ResumableSampler,
        loader_kwargs: dict[str, Any],
        max_steps: int,
        grad_clip: float = 35.0,
        autocast_dtype: torch.dtype | None = None,
        dist: DistInfo | None = None,
        logger=None,
        hooks: Iterable[Hook] = (),
        config_yaml: str = "",
        compat_check=None,
        overrides: list[str] | None = None,
    ):
        self.dist = dist or DistInfo()
        self.model = model
        self.ddp = (
            DistributedDataParallel(
                model, device_ids=[self.dist.device.index] if self.dist.device.type == "cuda" else None
            )
            if self.dist.distributed
            else None
        )
        self.optimizer = optimizer
        self.scheduler = scheduler
        self.dataset = dataset
        self.sampler = sampler
        self.loader_kwargs = dict(loader_kwargs)
        self.max_steps = int(max_steps)
        self.grad_clip = float(grad_clip)
        self.autocast_dtype = autocast_dtype
        # fp16 has a narrow range: small gradients underflow to 0 unless the loss is scaled up
        # first (bf16 keeps fp32's range and needs no scaler). Disabled, it is a pass-through.
        self.scaler = torch.amp.GradScaler(self.dist.device.type, enabled=autocast_dtype == torch.float16)
        self.logger = logger
        self.config_yaml = config_yaml
        self.overrides = list(overrides or [])
        self.compat_check = compat_check
        self.step = 0
        self.epoch = 0
        self.failed = False
        self.last_losses: dict[str, float] = {}
        # The model's scalar diagnostics of the last step (``FusionDetector.last_stats``) and
        # the last batch itself (hooks read them; the batch is freed with the next one).
        self.last_stats: dict[str, float] = {}
        self.last_batch = None
        self.last_batch_size = 0
        self.timer = StepTimer()
        self.hooks: list[Hook] = []
        for h in hooks:
            self.register(h)

    # ------------------------------------------------------------------ plumbing
    def register(self, hook: Hook) -> None:
        hook.trainer = self
        self.hooks.append(hook)

    @property
    def steps_per_epoch(self) -> int:
        bs = int(self.loader_kwargs["batch_size"])
        return self.sampler.num_samples // bs

    def _loader(self, start_batch: int) -> torch.utils.data.DataLoader:
        self.sampler.set_epoch(self.epoch)
        self.sampler.set_start(start_batch * int(self.loader_kwargs["batch_size"]))
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(self.epoch)
        gen = torch.Generator()
        gen.manual_seed(int(self.sampler.seed) + 1000 * self.epoch + self.dist.rank)
        kw = dict(self.loader_kwargs)
        kw.setdefault("multiprocessing_context", worker_context(int(kw.get("num_workers", 0))))
        return torch.utils.data.DataLoader(
            self.dataset, sampler=self.sampler, drop_last=True, generator=gen, **kw
        )

    # ------------------------------------------------------------------ loop
    def train(self) -> None:
        if self.steps_per_epoch < 1:
            raise ValueError(
                f"the training split has {len(self.dataset)} samples, fewer than one batch of "
                f"{self.loader_kwargs['batch_size']} per rank; lower trainer.batch_size or add data"
            )
        self.model.train()
        for h in self.hooks:
            h.before_train()
        try:
            # ``total`` is advanced before the after_step hooks, so a hook reading the timer sees
            # consistent numbers; the hooks' own time lands in the next step's ``total``.
            t_last = time.perf_counter()
            while self.step < self.max_steps:
                self.epoch = self.step // self.steps_per_epoch
                start = self.step % self.steps_per_epoch
                t_wait = time.perf_counter()
                for batch in _batches(self._loader(start)):
                    self.timer.data += time.perf_counter() - t_wait
                    for h in self.hooks:
                        h.before_step()
                    self.run_step(batch)
                    self.step += 1
                    now = time.perf_counter()
                    self.timer.total += now - t_last
                    t_last = now
                    for h in self.hooks:
                        h.after_step()
                    t_wait = time.perf_counter()
                    if self.step >= self.max_steps:
                        break
        except BaseException:
            self.failed = True
            raise
        finally:
            for h in self.hooks:
                h.after_train()

    def run_step(self, batch) -> None:
        t0 = time.perf_counter()
        batch = batch.to(self.dist.device, non_blocking=True)
        net = self.ddp if self.ddp is not None else self.model
        ctx = (
            torch.autocast(device_type=self.dist.device.type, dtype=self.autocast_dtype)
            if self.autocast_dtype is not None
            else nullcontext()
        )
        with ctx:
            loss_dict = net(batch)
        total = sum(loss_dict.values())
        values = {k: float(v.detach()) for k, v in loss_dict.items()}
        if not torch.isfinite(total):
            raise FloatingPointError(
                f"loss became non-finite at step {self.step + 1}: "
                + ", ".join(f"{k}={v:.4g}" for k, v in values.items())
                + "; training stopped, the last good checkpoint is kept (lower the lr or check the data)"
            )
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        if self.grad_clip > 0:
            self.scaler.unscale_(self.optimizer)  # clip the true gradients, not the scaled ones
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        # With fp16, a step whose gradients overflowed is skipped and the scale lowered.
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        values["loss"] = float(total.detach())
        self.last_losses = values
        self.last_stats = dict(getattr(self.model, "last_stats", None) or {})
        self.last_batch = batch
        self.last_batch_size = batch.batch_size
        self.timer.compute += time.perf_counter() - t0

    # ------------------------------------------------------------------ checkpoints
    def _hook_keys(self) -> list[str]:
        # Hook states are keyed by class name (numbered when repeated), so a resume with a
        # different set of hooks (e.g. evaluation switched on) gives each hook its own state.
        keys, seen = [], {}
        for h in self.hooks:
            name = type(h).__name__
            seen[name] = seen.get(name, 0) + 1
            keys.append(name if seen[name] == 1 else f"{name}#{seen[name]}")
        return keys

    def state_dict(self) -> dict[str, Any]:
        """The full training state. Collective in a distributed run: every rank must call it
        (each rank's RNG state is gathered, so a resume restores per-rank dropout streams)."""
        rngs = all_gather_objects(rng_state())
        return {
            "format_version": 1,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),  # {} unless fp16
            "step": self.step,
            "epoch": self.epoch,
            "world_size": self.dist.world_size,
            "rng": rngs[0],
            "rng_per_rank": rngs,
            "hooks": {k: h.state_dict() for k, h in zip(self._hook_keys(), self.hooks)},
            "config": self.config_yaml,
            "overrides": self.overrides,
        }

    def save_checkpoint(self, path: str | Path, _before_rename=None) -> None:
        """Collective (see ``state_dict``); only rank 0 writes."""
        state = self.state_dict()
        if self.dist.is_main:
            save_checkpoint(state, path, _before_rename=_before_rename)

    def resume(self, path: str | Path, state: dict[str, Any] | None = None) -> None:
        """Continue from the checkpoint at ``path`` (``state``: its already loaded contents)."""
        if state is None:
            state = load_checkpoint(path, map_location=self.dist.device)
        check_resumable(path, state, self.compat_check)
        load_model_state(self.model, state["model"], str(path))
        try:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            if self.scaler.is_enabled() and state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
        except (ValueError, KeyError) as e:
            raise CheckpointError(f"optimizer/scheduler state in {path} does not fit this run: {e}") from e
        self.step = int(state["step"])
        self.epoch = int(state["epoch"])
        hook_states = state.get("hooks", {})
        for key, h in zip(self._hook_keys(), self.hooks):
            if key in hook_states:
                h.load_state_dict(hook_states[key])
        self._restore_rng(state, str(path))

    def _restore_rng(self, state: dict[str, Any], path: str) -> None:
        per_rank = state.get("rng_per_rank") or [state["rng"]]
        if len(per_rank) == self.dist.world_size:
            set_rng_state(per_rank[self.dist.rank])
            return
        warnings.warn(
            f"{path} was written by a {len(per_rank)}-rank run and this run has {self.dist.world_size} "
            "rank(s): data shards and per-rank random streams differ, so the resumed run continues "
            "but does not repeat the original one exactly",
            UserWarning,
            stacklevel=3,
        )
        set_rng_state(per_rank[0])
        # Distinct, reproducible streams per rank, drawn from rank 0's restored stream.
        s = int(torch.randint(0, 2**62, (1,)).item()) + 1_000_003 * self.dist.rank
        random.seed(s)
        np.random.seed(s % (2**32))
        torch.manual_seed(s)


def _batches(loader: torch.utils.data.DataLoader):
    """Iterate ``loader``; a worker that dies while handing over a batch (the main process then
    sees its socket reset instead of torch's dead-worker RuntimeError) raises that RuntimeError."""
    it = iter(loader)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            return
        except (ConnectionError, EOFError) as e:
            pids = ", ".join(str(w.pid) for w in getattr(it, "_workers", []))
            raise RuntimeError(
                f"DataLoader worker (pid(s) {pids}) exited unexpectedly: the connection to it broke "
                f"while a batch was received ({type(e).__name__}: {e})"
            ) from e
        yield batch
