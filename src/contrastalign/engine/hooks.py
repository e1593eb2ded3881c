"""Hooks: checkpointing, periodic evaluation, logging and the progress bar live here, not in
the training loop (detectron2's SimpleTrainer + hooks).

A hook sees the trainer as ``self.trainer`` once registered. Hook state that must survive a
resume goes through ``state_dict`` / ``load_state_dict`` into the checkpoint.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

if TYPE_CHECKING:
    from contrastalign.engine.trainer import Trainer

__all__ = ["Hook", "CheckpointHook", "EvalHook", "LoggingHook", "ProgressHook"]


class Hook:
    trainer: Trainer

    def before_train(self) -> None: ...

    def after_train(self) -> None: ...

    def before_step(self) -> None: ...

    def after_step(self) -> None: ...

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        return None


class CheckpointHook(Hook):
    """Saves ``last.pt`` every ``every`` steps and when training ends normally (never after a
    failure, so the last good checkpoint stays intact)."""

    def __init__(self, directory: str | Path, every: int):
        self.directory = Path(directory)
        self.every = int(every)

    def after_step(self) -> None:
        t = self.trainer
        if self.every > 0 and t.step % self.every == 0 and t.step < t.max_steps:
            t.save_checkpoint(self.directory / "last.pt")

    def after_train(self) -> None:
        t = self.trainer
        if not t.failed:
            t.save_checkpoint(self.directory / "last.pt")


class EvalHook(Hook):
    """Runs ``eval_fn() -> {"mAP": ..., ...}`` every ``every`` steps (and not at the end: the
    final evaluation is the CLI's job), logs the metrics and keeps ``best.pt`` by mAP."""

    def __init__(self, every: int, eval_fn: Callable[[], dict[str, float]], best_path: str | Path | None):
        self.every = int(every)
        self.eval_fn = eval_fn
        self.best_path = Path(best_path) if best_path is not None else None
        self.best = -math.inf
        self.history: list[tuple[int, dict[str, float]]] = []

    def after_step(self) -> None:
        t = self.trainer
        if self.every <= 0 or t.step % self.every != 0:
            return
        metrics = self.eval_fn()
        t.model.train()
        self.history.append((t.step, metrics))
        if t.logger is not None:
            t.logger.log_scalars(
                {f"val/{k}": v for k, v in metrics.items() if isinstance(v, (int, float))}, t.step
            )
        score = metrics.get("mAP", -math.inf)
        if self.best_path is not None and score > self.best:
            self.best = score
            t.save_checkpoint(self.best_path)

    def state_dict(self) -> dict[str, Any]:
        return {"best": float(self.best), "history": [[s, m] for s, m in self.history]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = float(state.get("best", -math.inf))
        self.history = [(int(s), dict(m)) for s, m in state.get("history", [])]


class LoggingHook(Hook):
    """Every ``every`` steps: each loss term, the total, lr, samples/s and the share of step time
    spent outside forward/backward/step (data wait + hooks)."""

    def __init__(self, every: int):
        self.every = max(1, int(every))
        self._t0 = time.perf_counter()
        self._samples = 0

    def before_train(self) -> None:
        self._t0 = time.perf_counter()
        self._samples = 0

    def after_step(self) -> None:
        t = self.trainer
        self._samples += t.last_batch_size * t.dist.world_size
        if t.step % self.every != 0 or t.logger is None:
            return
        now = time.perf_counter()
        scalars = {f"train/{k}": v for k, v in t.last_losses.items()}
        scalars["train/lr"] = t.optimizer.param_groups[0]["lr"]
        scalars["train/samples_per_s"] = self._samples / max(now - self._t0, 1e-9)
        scalars["train/overhead_fraction"] = t.timer.overhead_fraction()
        t.logger.log_scalars(scalars, t.step)
        self._t0, self._samples = now, 0


class ProgressHook(Hook):
    """A tqdm bar showing the losses and samples/s."""

    def __init__(self, disable: bool = False):
        self.disable = disable
        self.bar = None

    def before_train(self) -> None:
        t = self.trainer
        self.bar = tqdm(
            total=t.max_steps,
            initial=t.step,
            desc="train",
            unit="step",
            disable=self.disable,
            dynamic_ncols=True,
        )

    def after_step(self) -> None:
        t = self.trainer
        self.bar.update(1)
        if t.step % 5 == 0 or t.step == t.max_steps:
            post = {"loss": f"{t.last_losses.get('loss', float('nan')):.3f}"}
            rate = self.bar.format_dict.get("rate")
            if rate:
                post["samples/s"] = f"{rate * t.last_batch_size * t.dist.world_size:.2f}"
            self.bar.set_postfix(post)

    def after_train(self) -> None:
        if self.bar is not None:
            self.bar.close()
