"""Assembling a training run from a composed config, then fitting and evaluating it.

    run = build(cfg, run_dir, task_overrides)   # model, optimiser, scheduler, data, hooks, trainer
    train_s = fit(run)                          # the training loop (engine/trainer.py + hooks)
    metrics = evaluate(run, train_s)            # the final robustness evaluation, metrics.json

``eval.align_also`` (a list of ``align/`` options) makes ``evaluate`` score the final model a
second time with each, beside the first (``metrics.align_<option>.json``).

``train(cfg, run_dir, task_overrides)`` is the whole job (``contrastalign-train``): the config
checks, the process group, the three steps above and the cleanup. Each ``build_*`` function
makes one part from the config (detectron2's ``DefaultTrainer.build_*``): ``build_model`` (the
detector, with ``trainer.init_from`` / ``init_fuser`` / ``init_camera_from``, models/init.py),
``build_optimizer`` (AdamW and the one-cycle schedule), ``build_hooks`` (periodic evaluation,
checkpoints, logging, visualisation, progress; the TensorBoard/rerun loggers are a hook too).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from contrastalign.engine import distributed as du
from contrastalign.engine.distributed import DistInfo
from contrastalign.engine.hooks import (
    CheckpointHook,
    EvalHook,
    Hook,
    LoggerHook,
    LoggingHook,
    ProgressHook,
    TrainVizHook,
)
from contrastalign.engine.trainer import Trainer
from contrastalign.logs import echo

__all__ = [
    "INIT_FROM_REQUIRED",
    "TrainingRun",
    "check_config",
    "build_model",
    "build_optimizer",
    "build_hooks",
    "build",
    "fit",
    "evaluate",
    "train",
    "align_alternatives",
    "align_metrics_path",
    "evaluate_with_align",
]

# The required-value sentinel of trainer.init_from in the stage-2 sweeps (sweeps/*.yaml).
INIT_FROM_REQUIRED = "LIDAR_PRETRAIN_CHECKPOINT"
HPARAM_KEYS = ("fusion._target_", "tau", "k", "temperature", "seed", "trainer.lr", "trainer.max_steps")


@dataclass
class TrainingRun:
    """What ``build`` assembles; ``fit`` and ``evaluate`` use it. ``settings`` are the final
    evaluation's noise settings (``eval.noise``); ``logging`` is rank 0's ``LoggerHook`` (None
    elsewhere); ``autocast`` the resolved ``trainer.autocast``; ``align_also`` the align nodes of
    the second evaluations (``eval.align_also``)."""

    cfg: DictConfig
    run_dir: Path
    info: DistInfo
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: object
    train_set: object
    val_set: object | None
    hooks: list[Hook]
    trainer: Trainer
    settings: list
    autocast: str
    logging: LoggerHook | None = None
    t_start: float = field(default_factory=time.perf_counter)
    # eval.align_also's composed align nodes, by option name (align_alternatives).
    align_also: dict = field(default_factory=dict)

    @property
    def logger(self):
        """The open ``MultiLogger`` (rank 0, once training started), else None."""
        return self.logging.logger if self.logging is not None else None


def check_config(cfg: DictConfig, task_overrides: list[str]) -> list:
    """Refuse a wrong ``trainer.init_*`` combination or an out-of-range value, warn for knobs the
    fusion ignores, before anything is built; returns the parsed ``eval.noise`` settings."""
    from contrastalign.config.ranges import check_ranges
    from contrastalign.data.misalign import parse_noise
    from contrastalign.engine.run import check_knobs
    from contrastalign.models.init import INIT_FUSER

    if cfg.trainer.init_from == INIT_FROM_REQUIRED:
        # The bench sweeps are stage 2 of BEVFusion's recipe and set this sentinel (a YAML
        # ``???`` would not do: OmegaConf merges it as "keep the value below", here null).
        raise ValueError(
            "this sweep starts every model from a LiDAR-only checkpoint and needs trainer.init_from=PATH: "
            "train one with `contrastalign-train -cd sweeps -cn lidar_pretrain hydra.sweep.dir=DIR` and pass "
            "trainer.init_from=DIR/0/checkpoints/last.pt (`make sweep NAME=...` runs both stages), "
            "or pass trainer.init_from=null to train from scratch"
        )
    if cfg.trainer.init_fuser not in INIT_FUSER:
        raise ValueError(
            f"trainer.init_fuser must be one of {list(INIT_FUSER)}, got {cfg.trainer.init_fuser!r}"
        )
    if cfg.trainer.init_fuser != "fresh" and not cfg.trainer.init_from:
        raise ValueError(
            f"trainer.init_fuser={cfg.trainer.init_fuser} starts the fuser from a LiDAR-only checkpoint and needs "
            "trainer.init_from=PATH (a fusion=lidar_only run's checkpoints/last.pt); or drop trainer.init_fuser"
        )
    check_ranges(cfg)  # k=-1, tau=2, ...: refused before anything is built
    check_knobs(cfg, task_overrides)
    return [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]


def align_alternatives(cfg: DictConfig) -> dict[str, DictConfig]:
    """The ``align`` node of each option in ``eval.align_also``, composed as ``align=<option>``
    alone (its defaults), by option name, each built once as a check. Refuses (``ValueError``) an
    unknown option, one named twice, and one that is the run's own ``align`` (the model would be
    scored twice the same way); a stage that cannot be built raises its own error.
    A fusion without a camera branch has no alignment stage (``build_detector``): it warns and
    returns {}, as there is nothing a second evaluation could change."""
    import warnings

    from hydra.utils import get_class

    from contrastalign.config.compose import ConfigError, compose_config

    names = [str(n) for n in (cfg.eval.get("align_also") or [])]
    if not names:
        return {}
    doubled = sorted({n for n in names if names.count(n) > 1})
    if doubled:
        raise ValueError(
            f"eval.align_also names {', '.join(doubled)} more than once; list each align option once"
        )
    if not get_class(str(cfg.fusion._target_)).needs_camera:
        warnings.warn(
            f"eval.align_also={names} is ignored: {str(cfg.fusion._target_).rsplit('.', 1)[-1]} has no camera "
            "branch, so no alignment stage (every align option scores it the same)",
            UserWarning,
            stacklevel=2,
        )
        return {}
    own = OmegaConf.to_container(cfg.align, resolve=True) if cfg.get("align") is not None else None
    nodes = {}
    for name in names:
        try:
            node = compose_config([f"align={name}"]).align
        except ConfigError as e:
            raise ValueError(f"eval.align_also: {name!r} is not an option of align/ ({e})") from e
        if OmegaConf.to_container(node, resolve=True) == own:
            raise ValueError(
                f"eval.align_also: align={name} is the run's own align; the final evaluation already scores "
                "it (list the other options, e.g. eval.align_also=[edges] with align=none)"
            )
        # Built once now, so that a stage that cannot be built (e.g. missing weights) fails before
        # the training rather than after it.
        from contrastalign.models.align import build_aligner

        build_aligner(node)
        nodes[name] = node
    return nodes


def align_metrics_path(run_dir: Path, option: str) -> Path:
    """Where ``evaluate`` writes the metrics of the second evaluation with ``align=<option>``:
    ``<run>/metrics.align_<option>.json`` (its per-sample tables: ``.per_sample.npz`` beside it)."""
    return Path(run_dir) / f"metrics.align_{option}.json"


def build_model(cfg: DictConfig, info: DistInfo, init_state=None, camera_state=None) -> torch.nn.Module:
    """The detector on ``info.device``, started from ``init_state`` (``trainer.init_from``'s
    model state, then ``trainer.init_fuser``) and ``camera_state`` (``trainer.init_camera_from``)
    where given, then ``trainer.channels_last`` and ``trainer.compile``. Rank 0 says what was
    loaded."""
    from contrastalign.engine.levers import apply_channels_last, apply_compile
    from contrastalign.models.detector import build_detector
    from contrastalign.models.init import (
        camera_branch,
        fuser_conv_key,
        init_camera_from,
        init_fuser_from_lidar,
        init_model_from,
    )

    model = build_detector(cfg).to(info.device)
    if init_state is not None:
        report = init_model_from(model, init_state, str(cfg.trainer.init_from))
        if info.is_main:
            new_modules = ", ".join(sorted({k.split(".", 1)[0] for k in report["new"]})) or "none"
            mismatch = f" ({'; '.join(report['shape_mismatch'])})" if report["shape_mismatch"] else ""
            echo(
                f"trainer.init_from={cfg.trainer.init_from}: {len(report['loaded'])} tensors loaded, "
                f"{len(report['new'])} new ({new_modules}) and {len(report['shape_mismatch'])} of another "
                f"shape{mismatch} keep their fresh init"
                + (" (the fuser's conv then starts as below)" if cfg.trainer.init_fuser == "lidar" else "")
            )
        if cfg.trainer.init_fuser == "lidar":
            start, stop = init_fuser_from_lidar(model, init_state, str(cfg.trainer.init_from))
            if info.is_main:
                echo(
                    f"trainer.init_fuser=lidar: {fuser_conv_key(model)} takes the LiDAR-only conv in its input "
                    f"channels [{start}, {stop}), zeros elsewhere: the model starts as the LiDAR-only one"
                )
    if camera_state is not None:
        loaded = init_camera_from(model, camera_state, str(cfg.trainer.init_camera_from))
        if info.is_main:
            echo(
                f"trainer.init_camera_from={cfg.trainer.init_camera_from}: {len(loaded)} tensors of the camera "
                f"branch ({', '.join(camera_branch(model))}) loaded"
            )
    if cfg.trainer.channels_last:
        apply_channels_last(model)
    if cfg.trainer.compile:
        apply_compile(model)
    return model


def build_optimizer(cfg: DictConfig, model: torch.nn.Module):
    """``(optimizer, scheduler)``: AdamW and the one-cycle schedule of ``trainer.*``."""
    from contrastalign.engine.optim import build_optimizer as adamw
    from contrastalign.engine.optim import build_scheduler

    optimizer = adamw(model, float(cfg.trainer.lr), float(cfg.trainer.weight_decay))
    scheduler = build_scheduler(
        optimizer,
        float(cfg.trainer.lr),
        int(cfg.trainer.max_steps),
        float(cfg.trainer.pct_start),
        float(cfg.trainer.div_factor),
        float(cfg.trainer.final_div_factor),
    )
    return optimizer, scheduler


def _make_loggers(cfg: DictConfig, run_dir: Path, resumed: bool = False):
    """``make(restored) -> loggers`` for ``LoggerHook``. A fresh run writes ``recording.rrd``
    (removing the parts of an earlier run's recording: the files are one run's). A resumed run
    keeps every file there and continues the recording in the next ``recording.<n>.rrd``, with
    the id the checkpoint stored (``restored``), else the first file's; TensorBoard appends an
    events file of its own to ``tb/`` either way."""

    def make(restored: dict) -> list:
        loggers = []
        if cfg.logger.tensorboard:
            from contrastalign.viz.tensorboard import TensorBoardLogger

            loggers.append(TensorBoardLogger(run_dir / "tb"))
        if cfg.logger.rerun:
            from contrastalign.viz.rerun import RerunLogger, recording_files, recording_id_of

            files = recording_files(run_dir)
            if not resumed:
                for stale in files[1:]:
                    stale.unlink()
                path, rid = run_dir / "recording.rrd", None
            else:
                path = run_dir / (f"recording.{len(files)}.rrd" if files else "recording.rrd")
                rid = restored.get("rerun_recording_id") or (recording_id_of(files[0]) if files else None)
                if files and rid is None:
                    import warnings

                    warnings.warn(
                        f"the checkpoint stores no rerun recording id and {files[0]} cannot be read, so {path} "
                        "starts a recording of its own (the viewer shows the two side by side)",
                        UserWarning,
                        stacklevel=2,
                    )
            loggers.append(RerunLogger(path, max_frames=10**9, recording_id=rid))
        return loggers

    return make


def build_hooks(
    cfg: DictConfig, model: torch.nn.Module, val_set, info: DistInfo, run_dir: Path, resumed: bool = False
) -> tuple[list[Hook], LoggerHook | None]:
    """The training hooks, in their order, and rank 0's ``LoggerHook`` (first, so the others
    find ``trainer.logger``). The periodic evaluation scores ``trainer.eval_samples`` of
    ``val_set`` (mAP, NDS) every ``trainer.eval_every`` steps. ``resumed``: the run continues a
    checkpoint, and its recording continues the one already in ``run_dir``."""
    from contrastalign.engine.evaluate import gather_results, predict_split
    from contrastalign.evaluation.robustness import evaluate_setting

    ckpt_dir = run_dir / "checkpoints"

    def periodic_eval() -> dict:
        model.eval()
        local = predict_split(
            lambda b: model(b),
            val_set,
            info.device,
            int(cfg.eval.batch_size),
            0,
            max_samples=int(cfg.trainer.eval_samples),
            progress=False,
            desc="val",
        )
        merged = gather_results(local)  # in dataset order, as one rank would have them
        if not info.is_main:
            return {}
        m = evaluate_setting(merged, with_breakdown=False)
        return {"mAP": m["mAP"], "NDS": m["NDS"]}

    logging = LoggerHook(_make_loggers(cfg, run_dir, resumed)) if info.is_main else None
    hooks: list[Hook] = [logging] if logging is not None else []
    # LoggingHook before CheckpointHook: the recording flushed with a checkpoint holds that step's
    # loss, so an interrupt right after the checkpoint loses no step on resume.
    hooks.append(LoggingHook(int(cfg.trainer.log_every)))
    # EvalHook before CheckpointHook: a checkpoint at an evaluation step holds its best mAP.
    if val_set is not None:
        hooks.append(EvalHook(int(cfg.trainer.eval_every), periodic_eval, ckpt_dir / "best.pt"))
    hooks.append(CheckpointHook(ckpt_dir, int(cfg.trainer.checkpoint_every)))
    if int(cfg.logger.viz_every) > 0:
        hooks.append(TrainVizHook(int(cfg.logger.viz_every)))
    hooks.append(ProgressHook(disable=not (cfg.trainer.progress and info.is_main)))
    return hooks, logging


def build(
    cfg: DictConfig,
    run_dir: str | Path,
    task_overrides: list[str],
    info: DistInfo | None = None,
    settings: list | None = None,
) -> TrainingRun:
    """Seed, check the run directory, read the checkpoints the config names (a resume's is
    checked against ``cfg`` before anything is built), then build the data, the model, the
    optimiser, the hooks and the trainer (resumed where ``trainer.resume`` says so).
    ``info``: this process's ``DistInfo`` (default: ``init_distributed(cfg.device)``);
    ``settings``: the final evaluation's (default: parsed from ``eval.noise``)."""
    from contrastalign.data.dataset import build_dataset
    from contrastalign.data.misalign import parse_noise
    from contrastalign.engine.checkpoint import load_checkpoint
    from contrastalign.engine.levers import resolve_autocast
    from contrastalign.engine.run import (
        autocast_dtype,
        check_output_dir,
        loader_kwargs,
        resume_config_diff,
        seed_everything,
    )
    from contrastalign.engine.trainer import ResumableSampler, check_resumable

    t_start = time.perf_counter()
    run_dir = Path(run_dir)
    info = info if info is not None else du.init_distributed(str(cfg.device))
    if settings is None:
        settings = [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]
    align_also = align_alternatives(cfg)  # a wrong option fails now, not after the training
    seed_everything(int(cfg.seed), info.rank, bool(cfg.trainer.deterministic))
    if info.is_main:
        check_output_dir(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    resume = cfg.trainer.resume
    if resume == "auto":
        resume = str(ckpt_dir / "last.pt") if (ckpt_dir / "last.pt").exists() else None

    def compat_check(saved_yaml: str) -> list[str]:
        return resume_config_diff(saved_yaml, cfg)

    resume_state = None
    if resume:
        # Read and check the checkpoint before building anything: a bad or incompatible one
        # fails in seconds and leaves the run directory untouched.
        resume_state = load_checkpoint(resume, map_location=info.device)
        check_resumable(resume, resume_state, compat_check)
    init_state = camera_state = None
    if cfg.trainer.init_from and not resume:
        init_state = load_checkpoint(cfg.trainer.init_from, map_location=info.device)["model"]
    if cfg.trainer.init_camera_from and not resume:
        camera_state = load_checkpoint(cfg.trainer.init_camera_from, map_location=info.device)["model"]

    train_set = build_dataset(cfg, "train")
    model = build_model(cfg, info, init_state, camera_state)
    del init_state, camera_state
    autocast = resolve_autocast(str(cfg.trainer.autocast), info.device)
    optimizer, scheduler = build_optimizer(cfg, model)
    sampler = ResumableSampler(train_set, info.world_size, info.rank, shuffle=True, seed=int(cfg.seed))
    val_set = build_dataset(cfg, "val", train=False) if cfg.trainer.eval_every > 0 else None
    hooks, logging = build_hooks(cfg, model, val_set, info, run_dir, resumed=resume_state is not None)
    trainer = Trainer(
        model,
        optimizer,
        scheduler,
        train_set,
        sampler,
        loader_kwargs(int(cfg.trainer.batch_size), int(cfg.trainer.num_workers), info.device),
        max_steps=int(cfg.trainer.max_steps),
        grad_clip=float(cfg.trainer.grad_clip),
        autocast_dtype=autocast_dtype(autocast),
        dist=info,
        hooks=hooks,
        config_yaml=OmegaConf.to_yaml(cfg, resolve=True),
        overrides=[o for o in task_overrides if not o.startswith("trainer.resume")],
        compat_check=compat_check,
    )
    if resume_state is not None:
        trainer.resume(resume, state=resume_state)
    return TrainingRun(
        cfg=cfg,
        run_dir=run_dir,
        info=info,
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        train_set=train_set,
        val_set=val_set,
        hooks=hooks,
        trainer=trainer,
        settings=settings,
        autocast=autocast,
        logging=logging,
        t_start=t_start,
        align_also=align_also,
    )


def fit(run: TrainingRun) -> float:
    """Train to ``trainer.max_steps``; returns the seconds it took."""
    t = time.perf_counter()
    run.trainer.train()
    return time.perf_counter() - t


def _score(run: TrainingRun, progress: bool, logger=None, frames: int = 0) -> tuple[dict, dict]:
    """``run_robustness`` of ``run.model`` under ``run.settings``: (metrics, per-sample tables),
    complete on rank 0 ({} elsewhere)."""
    from contrastalign.engine.evaluate import run_robustness

    tables: dict = {}
    metrics = run_robustness(
        lambda b: run.model(b),
        run.cfg,
        run.settings,
        run.info.device,
        logger=logger,
        frames=frames,
        progress=progress,
        tables=tables,
    )
    return metrics, tables


def _run_record(run: TrainingRun, train_s: float) -> dict:
    cfg = run.cfg
    return {
        "train_seconds": train_s,
        "total_seconds": time.perf_counter() - run.t_start,
        "steps": run.trainer.step,
        "world_size": run.info.world_size,
        "device": str(run.info.device),
        "overhead_fraction": run.trainer.timer.overhead_fraction(),
        "autocast": run.autocast,
        "channels_last": bool(cfg.trainer.channels_last),
        "compile": bool(cfg.trainer.compile),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
    }


def evaluate(run: TrainingRun, train_s: float = float("nan")) -> dict:
    """The final evaluation of the trained model under ``run.settings``: ``metrics.json`` and
    ``per_sample.npz`` in the run directory, the hparams to the loggers, the table printed (rank
    0); then, for each option of ``eval.align_also``, the same evaluation with that alignment
    stage (``evaluate_with_align``). Returns the first evaluation's metrics (rank 0) or {}."""
    from contrastalign.evaluation.bootstrap import save_tables
    from contrastalign.evaluation.robustness import per_sample_path, write_metrics
    from contrastalign.evaluation.table import format_metrics_table

    cfg, info, out, model = run.cfg, run.info, run.run_dir, run.model
    du.broadcast_module_state(model)
    model.eval()
    # Redrawn bars only clutter a log file or a cluster job's output.
    progress = bool(cfg.trainer.progress) and sys.stderr.isatty()
    frames = int(cfg.logger.rerun_frames) if cfg.logger.rerun else 0
    metrics, tables = _score(run, progress, logger=run.logger, frames=frames)
    if info.is_main:
        metrics["run"] = _run_record(run, train_s)
        write_metrics(metrics, out / "metrics.json")
        save_tables(tables, per_sample_path(out / "metrics.json"))
        if run.logger is not None:
            run.logger.log_hparams(hparams(cfg), final_metrics(metrics))
        echo("\n" + format_metrics_table(metrics))
        echo(f"\nrun directory : {out}")
        echo(f"metrics       : {out / 'metrics.json'}")
        if cfg.logger.rerun:
            from contrastalign.viz.rerun import recording_files

            files = " ".join(str(p) for p in recording_files(out)) or str(out / "recording.rrd")
            echo(f"recording     : {files}   (view: rerun {files})")
        if cfg.logger.tensorboard:
            echo(f"tensorboard   : {out / 'tb'}   (view: tensorboard --logdir {out / 'tb'})")
    for option, node in run.align_also.items():
        evaluate_with_align(run, option, node, train_s, progress)  # every rank: the shards are gathered
    if not info.is_main:
        return metrics
    echo(f"wall time     : {time.perf_counter() - run.t_start:.0f} s (training {train_s:.0f} s)")
    return metrics


def evaluate_with_align(
    run: TrainingRun, option: str, node: DictConfig, train_s: float = float("nan"), progress: bool = False
) -> dict:
    """The final evaluation again, with the alignment stage of ``node`` (``align=<option>``) in
    place of the run's own, on the same settings and samples: ``align_metrics_path`` and its
    per-sample tables (rank 0). The stage has no weights, so the detector's are the trained ones;
    the run's own stage is put back afterwards. Returns the metrics (rank 0) or {}."""
    from contrastalign.evaluation.bootstrap import save_tables
    from contrastalign.evaluation.robustness import per_sample_path, write_metrics
    from contrastalign.evaluation.table import format_metrics_table
    from contrastalign.models.align import build_aligner

    model = run.model
    own = model.align
    model.align = build_aligner(node).to(run.info.device).eval()
    try:
        metrics, tables = _score(run, progress)
    finally:
        model.align = own
    if not run.info.is_main:
        return metrics
    metrics["run"] = {
        **_run_record(run, train_s),
        "align": option,
        "align_config": OmegaConf.to_container(node),
    }
    path = align_metrics_path(run.run_dir, option)
    write_metrics(metrics, path)
    save_tables(tables, per_sample_path(path))
    echo(f"\nalign={option} (eval.align_also), the same model:\n" + format_metrics_table(metrics))
    echo(f"metrics       : {path}")
    return metrics


def train(cfg: DictConfig, run_dir: str | Path, task_overrides: list[str], threads: int = 0) -> dict:
    """The training job: check the config, join the process group, ``build``, ``fit``,
    ``evaluate``; returns the final metrics (rank 0) or {}. ``task_overrides`` (the command-line
    overrides) are stored in checkpoints as their record. ``threads``: torch's threads where
    ``trainer.threads`` is 0 (e.g. a parallel launcher's share of the cores; 0 = torch's default)."""
    t_start = time.perf_counter()
    task_overrides = list(task_overrides)
    settings = check_config(cfg, task_overrides)
    threads = int(cfg.trainer.threads) or int(threads)
    if threads > 0:
        torch.set_num_threads(threads)
    info = du.init_distributed(str(cfg.device))
    run = None
    finished = False
    try:
        run = build(cfg, run_dir, task_overrides, info, settings)
        run.t_start = t_start
        train_s = fit(run)
        metrics = evaluate(run, train_s)
        finished = True
        return metrics
    finally:
        if run is not None and run.logging is not None:
            # Also after a failure: what was logged up to it stays readable.
            run.logging.close()
        del run
        du.destroy(barrier=finished)


def hparams(cfg: DictConfig) -> dict:
    """The run's hyper-parameters for TensorBoard's HParams table (the fusion by class name)."""
    hp = {k: OmegaConf.select(cfg, k) for k in HPARAM_KEYS}
    return {
        k.replace("._target_", ""): (str(v).rsplit(".", 1)[-1] if k.endswith("_target_") else v)
        for k, v in hp.items()
    }


def final_metrics(metrics: dict) -> dict:
    """The final scalars beside the hparams: clean mAP and NDS, the mean RCE of each kind."""
    final = {"mAP": metrics["clean"]["mAP"], "NDS": metrics["clean"]["NDS"]}
    for kind in ("spatial", "temporal"):
        if "mean" in metrics["RCE"][kind]:
            final[f"RCE_{kind}"] = metrics["RCE"][kind]["mean"]
    return final
