"""Hooks: checkpointing, periodic evaluation, logging and the progress bar live here, not in
the training loop (detectron2's SimpleTrainer + hooks).

A hook sees the trainer as ``self.trainer`` once registered. Hook state that must survive a
resume goes through ``state_dict`` / ``load_state_dict`` into the checkpoint.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from contrastalign.engine.checkpoint import rng_state, set_rng_state
from contrastalign.engine.distributed import broadcast_module_state, broadcast_object
from contrastalign.logs import echo

if TYPE_CHECKING:
    from contrastalign.engine.trainer import Trainer

__all__ = [
    "Hook",
    "LoggerHook",
    "CheckpointHook",
    "EvalHook",
    "LoggingHook",
    "ProgressHook",
    "TrainVizHook",
    "train_frame",
    "sample_frame",
]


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


class LoggerHook(Hook):
    """The run's loggers (TensorBoard, rerun) as one ``viz.logger.MultiLogger``, opened when
    training starts (``make_loggers(restored) -> list of loggers``) and handed to the other hooks
    as ``trainer.logger``: register it first. They stay open after training, for the final
    evaluation's frames and the hparams; ``close()`` them when the run ends, also after a
    failure (what was logged up to it stays readable).

    Its checkpointed state is the rerun recording's id (``rerun_recording_id``): a resumed run
    gets it back as ``restored`` and continues that recording in a file of its own."""

    def __init__(self, make_loggers: Callable[[dict], list]):
        self.make_loggers = make_loggers
        self.logger = None
        self.restored: dict[str, Any] = {}

    def before_train(self) -> None:
        if self.logger is None:
            from contrastalign.viz.logger import MultiLogger

            self.logger = MultiLogger(self.make_loggers(self.restored))
        self.trainer.logger = self.logger

    def state_dict(self) -> dict[str, Any]:
        loggers = self.logger.loggers if self.logger is not None else []
        for lg in loggers:
            if hasattr(lg, "flush"):
                lg.flush()  # a checkpoint is being written: the recording up to it goes to disk
        ids = [lg.recording_id for lg in loggers if hasattr(lg, "recording_id")]
        return {"rerun_recording_id": ids[0]} if ids else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.restored = dict(state)

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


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
    final evaluation is the CLI's job), logs the metrics and keeps ``best.pt`` by mAP.

    Register it before ``CheckpointHook``, so that a checkpoint written at an evaluation step
    already holds that evaluation's ``best``. The evaluation does not touch the training RNG
    streams (they are saved and restored around it), so switching it on or off does not change
    the training trajectory, and a resume is exact whatever the evaluation consumed.

    In a distributed run ``eval_fn`` is called on every rank (it may gather); only rank 0's
    metrics count, and they are broadcast so that every rank takes the same ``best.pt`` decision
    (saving a checkpoint is collective).
    """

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
        saved_rng = rng_state()
        # Ranks evaluate their shards with rank 0's model: DDP syncs parameters, but each rank
        # updated its own BatchNorm statistics in its last forward.
        broadcast_module_state(t.model)
        try:
            metrics = broadcast_object(self.eval_fn())
        finally:
            set_rng_state(saved_rng)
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
    """Every ``every`` steps: each loss term, the total, lr, samples/s and the share of the loop's
    wall time spent outside forward/backward/step (data wait + hooks), both over the steps since
    the previous log; and the model's diagnostics (``Trainer.last_stats``, e.g. ContrastAlign's
    ``align/positives``, ``align/gt_positive_share``, ``align/margin``), averaged over the steps
    since the previous log that reported each."""

    def __init__(self, every: int):
        self.every = max(1, int(every))
        self._t0 = time.perf_counter()
        self._samples = 0
        self._timer0 = (0.0, 0.0)
        self._stats: dict[str, list[float]] = {}

    def before_train(self) -> None:
        self._t0 = time.perf_counter()
        self._samples = 0
        self._timer0 = (self.trainer.timer.compute, self.trainer.timer.total)
        self._stats = {}

    def after_step(self) -> None:
        t = self.trainer
        self._samples += t.last_batch_size * t.dist.world_size
        for k, v in t.last_stats.items():
            acc = self._stats.setdefault(k, [0.0, 0.0])
            acc[0] += float(v)
            acc[1] += 1.0
        if t.step % self.every != 0 or t.logger is None:
            return
        now = time.perf_counter()
        scalars = {f"train/{k}": v for k, v in t.last_losses.items()}
        scalars.update({f"train/{k}": total / n for k, (total, n) in self._stats.items()})
        self._stats = {}
        scalars["train/lr"] = t.optimizer.param_groups[0]["lr"]
        scalars["train/samples_per_s"] = self._samples / max(now - self._t0, 1e-9)
        # Over the steps since the last log (the cumulative share hides a slow phase).
        d_compute = t.timer.compute - self._timer0[0]
        d_total = t.timer.total - self._timer0[1]
        scalars["train/overhead_fraction"] = 1.0 - d_compute / d_total if d_total > 0 else 0.0
        t.logger.log_scalars(scalars, t.step)
        self._t0, self._samples = now, 0
        self._timer0 = (t.timer.compute, t.timer.total)


class ProgressHook(Hook):
    """A tqdm bar showing the losses and samples/s.

    When the stream is not a terminal (a log file, a cluster job), a redrawn bar only clutters
    the log with carriage returns; then one plain line is printed every ``max_steps / lines``
    steps instead.
    """

    def __init__(self, disable: bool = False, stream=None, lines: int = 20):
        self.disable = disable
        self.stream = stream
        self.lines = max(1, int(lines))
        self.bar = None
        self._plain_every = 0
        self._t0 = 0.0
        self._step0 = 0

    def _is_tty(self) -> bool:
        stream = self.stream if self.stream is not None else sys.stderr
        return bool(getattr(stream, "isatty", lambda: False)())

    def before_train(self) -> None:
        t = self.trainer
        if not self.disable and not self._is_tty():
            self._plain_every = max(1, t.max_steps // self.lines)
            self._t0, self._step0 = time.perf_counter(), t.step
            return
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
        if self._plain_every:
            if t.step % self._plain_every == 0 or t.step == t.max_steps:
                self._print_line()
            return
        if self.bar is None:
            return
        self.bar.update(1)
        if t.step % 5 == 0 or t.step == t.max_steps:
            post = {"loss": f"{t.last_losses.get('loss', float('nan')):.3f}"}
            rate = self.bar.format_dict.get("rate")
            if rate:
                post["samples/s"] = f"{rate * t.last_batch_size * t.dist.world_size:.2f}"
            self.bar.set_postfix(post)

    def _print_line(self) -> None:
        t = self.trainer
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        rate = (t.step - self._step0) * t.last_batch_size * t.dist.world_size / elapsed
        lr = t.optimizer.param_groups[0]["lr"]
        # Through the job logging (stderr and train.log) in a Hydra run, printed otherwise.
        echo(
            f"train step {t.step}/{t.max_steps} ({100 * t.step / t.max_steps:.0f}%)  "
            f"loss {t.last_losses.get('loss', float('nan')):.4f}  lr {lr:.3g}  {rate:.2f} samples/s",
            logger="contrastalign.progress",
            stream=self.stream,
            err=True,
        )

    def after_train(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def train_frame(batch, i: int, aux: dict) -> dict:
    """What the visualisation hook hands a logger for sample ``i`` of a training batch (NumPy,
    augmented LiDAR frame): ``points`` (N, 5), ``gt_boxes`` (M, 9), ``gt_labels`` (M,),
    ``gt_counterparts`` (M, 3), ``bev`` name -> (C, H, W) (camera, lidar, fused, heatmap, those the
    model has) and ``instances`` (the fusion's viz entry for this sample, if it has one)."""
    return sample_frame(
        batch,
        i,
        aux,
        gt_boxes=batch.gt_boxes[i].cpu().numpy(),
        gt_labels=batch.gt_labels[i].cpu().numpy(),
        gt_counterparts=batch.counterparts(i).cpu().numpy(),
    )


def sample_frame(batch, i: int, aux: dict, **fields) -> dict:
    """What every logged frame of sample ``i`` holds (NumPy): its real ``points`` (N, 5), the
    model's ``bev`` maps (camera, lidar, fused, heatmap: those it has) and ``instances`` (the
    fusion's viz entry, if any); plus ``fields``. ``train_frame`` and the evaluation's
    ``engine/evaluate.py:eval_frame`` add their own."""
    n = int(batch.points_mask[i].sum())
    frame = {
        "points": batch.points[i, :n].cpu().numpy(),
        **fields,
        "bev": {
            k: aux[k][i].detach().float().cpu().numpy()
            for k in ("camera", "lidar", "fused", "heatmap")
            if aux.get(k) is not None
        },
    }
    viz = aux.get("viz") or {}
    if "instances" in viz and i < len(viz["instances"]):
        frame["instances"] = viz["instances"][i]
    return frame


class TrainVizHook(Hook):
    """Every ``every`` steps (and at step 1), the training batch's first sample as the model saw
    it at that step: its BEV maps, and for the instance fusions the proposals, positives,
    negatives and matches, to the logger (``log_train_frame``: rerun on the ``step`` timeline,
    TensorBoard images at that step). Scrubbing through the steps shows the alignment form, or
    fail to. The model builds this data only on these steps (``FusionDetector.capture_train_viz``)."""

    def __init__(self, every: int):
        self.every = int(every)

    def _due(self, step: int) -> bool:
        return self.every > 0 and (step == 1 or step % self.every == 0)

    def before_step(self) -> None:
        t = self.trainer
        if hasattr(t.model, "capture_train_viz"):
            t.model.capture_train_viz = t.logger is not None and self._due(t.step + 1)

    def after_step(self) -> None:
        t = self.trainer
        aux = getattr(t.model, "last_train_aux", None)
        if t.logger is None or not self._due(t.step) or aux is None or t.last_batch is None:
            return
        t.logger.log_train_frame(t.step, train_frame(t.last_batch, 0, aux))
        t.model.capture_train_viz = False
        t.model.last_train_aux = None
