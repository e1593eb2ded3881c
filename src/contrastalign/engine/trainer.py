"""A plain training loop with a small hook protocol (detectron2's SimpleTrainer, Lightning-free).

``run_step`` is the whole loop body: fetch a batch, ``losses = model(batch)``, sum, check
finite, zero_grad, backward, clip, step. Everything else (checkpoints, evaluation, logging,
progress) is a hook. Steps, not epochs, are the unit; the epoch is derived from the step, and
the sampler skips what an interrupted epoch already consumed, so a resumed run continues
exactly where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch
import torch.utils.data
from torch.nn.parallel import DistributedDataParallel

from contrastalign.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from contrastalign.engine.distributed import DistInfo
from contrastalign.engine.hooks import Hook

__all__ = ["Trainer", "ResumableSampler", "StepTimer"]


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
    """Splits wall time into data wait, compute (forward/backward/step) and the rest (hooks)."""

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
        autocast_dtype: None, or ``torch.bfloat16`` / ``torch.float16`` for autocast.
        dist: the ``DistInfo`` of this process.
        config_yaml: the resolved config, stored in checkpoints.
        overrides: the run's Hydra overrides, stored in checkpoints (``contrastalign-eval`` composes
            the same config from them).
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
        self.logger = logger
        self.config_yaml = config_yaml
        self.overrides = list(overrides or [])
        self.compat_check = compat_check
        self.step = 0
        self.epoch = 0
        self.failed = False
        self.last_losses: dict[str, float] = {}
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
        return torch.utils.data.DataLoader(
            self.dataset, sampler=self.sampler, drop_last=True, generator=gen, **self.loader_kwargs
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
            while self.step < self.max_steps:
                self.epoch = self.step // self.steps_per_epoch
                start = self.step % self.steps_per_epoch
                t_fetch = time.perf_counter()
                for batch in self._loader(start):
                    self.timer.data += time.perf_counter() - t_fetch
                    for h in self.hooks:
                        h.before_step()
                    self.run_step(batch)
                    self.step += 1
                    for h in self.hooks:
                        h.after_step()
                    self.timer.total += time.perf_counter() - t_fetch
                    t_fetch = time.perf_counter()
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
        total.backward()
        if self.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        values["loss"] = float(total.detach())
        self.last_losses = values
        self.last_batch_size = batch.batch_size
        self.timer.compute += time.perf_counter() - t0

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "format_version": 1,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "epoch": self.epoch,
            "rng": rng_state(),
            "hooks": [h.state_dict() for h in self.hooks],
            "config": self.config_yaml,
            "overrides": self.overrides,
        }

    def save_checkpoint(self, path: str | Path, _before_rename=None) -> None:
        if self.dist.is_main:
            save_checkpoint(self.state_dict(), path, _before_rename=_before_rename)

    def resume(self, path: str | Path) -> None:
        state = load_checkpoint(path, map_location=self.dist.device)
        if self.compat_check is not None:
            mismatched = self.compat_check(state.get("config", ""))
            if mismatched:
                raise CheckpointError(
                    f"cannot resume from {path}: its config differs from this run's in keys that shape the model "
                    f"or the run: {', '.join(mismatched)}; resume with the original config or start a new run"
                )
        load_model_state(self.model, state["model"], str(path))
        try:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
        except (ValueError, KeyError) as e:
            raise CheckpointError(f"optimizer/scheduler state in {path} does not fit this run: {e}") from e
        self.step = int(state["step"])
        self.epoch = int(state["epoch"])
        hook_states = state.get("hooks", [])
        for h, hs in zip(self.hooks, hook_states):
            h.load_state_dict(hs)
        set_rng_state(state["rng"])
