"""``contrastalign-train``: train, then evaluate under the configured noise settings.

    contrastalign-train                                   # demo preset, synthetic world, CPU
    contrastalign-train fusion=contrastalign k=8 tau=0.1
    contrastalign-train -cd sweeps -cn tau                # a multirun ablation (sweeps/tau.yaml)
    torchrun --standalone --nproc_per_node=8 -m contrastalign.train preset=nuscenes data=nuscenes data.root=/data/nuscenes

Output layout (the run directory, ``outputs/<date>/<time>`` or ``multirun/.../<job>``):
``checkpoints/{last,best}.pt``, ``metrics.json``, ``tb/``, ``recording.rrd``, ``.hydra/``.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from contrastalign.config import register_configs
from contrastalign.logs import echo

register_configs()

# The required-value sentinel of trainer.init_from in the stage-2 sweeps (sweeps/*.yaml).
INIT_FROM_REQUIRED = "LIDAR_PRETRAIN_CHECKPOINT"


def launcher_threads(n_jobs: int | None, cores: int | None = None) -> int:
    """Torch threads for one job of a parallel local launcher (joblib) running ``n_jobs`` jobs:
    cores // n_jobs, at least 1, so that jobs x threads fits the machine (joblib's negative
    n_jobs: cores + 1 + n_jobs). 0 (torch's default) without such a launcher (``n_jobs`` None/0)."""
    if not n_jobs:
        return 0
    cores = cores or os.cpu_count() or 1
    n = int(n_jobs) if int(n_jobs) > 0 else max(1, cores + 1 + int(n_jobs))
    return max(1, cores // n)


def _launcher_n_jobs() -> int | None:
    """The Hydra launcher's ``n_jobs`` (joblib), None outside Hydra or for other launchers."""
    if not HydraConfig.initialized():
        return None
    launcher = HydraConfig.get().launcher
    return launcher.get("n_jobs") if launcher is not None else None


def _run_id() -> str:
    # torchrun ranks must agree on one directory: key it on the elastic run id when present.
    rid = os.environ.get("TORCHELASTIC_RUN_ID")
    if rid and os.environ.get("WORLD_SIZE", "1") != "1":
        return f"torchrun/{rid}"
    return datetime.now().strftime("%Y-%m-%d/%H-%M-%S")


def _output_subdir() -> str | None:
    # Only rank 0 writes Hydra's .hydra/ files.
    return ".hydra" if os.environ.get("RANK", "0") == "0" else None


if not OmegaConf.has_resolver("ca_run_id"):
    OmegaConf.register_new_resolver("ca_run_id", _run_id, use_cache=True)
    OmegaConf.register_new_resolver("ca_output_subdir", _output_subdir)


def train(
    cfg: DictConfig, out_dir: str | Path | None = None, task_overrides: list[str] | None = None
) -> dict:
    """The training job; returns the final metrics (rank 0) or {}.

    ``out_dir`` (the run directory) and ``task_overrides`` (the command-line overrides, stored
    in checkpoints for ``contrastalign-eval``) default to Hydra's; pass them to call this
    outside a Hydra app (tests).
    """
    import torch

    from contrastalign.config.ranges import check_ranges
    from contrastalign.data.dataset import build_dataset
    from contrastalign.data.misalign import parse_noise
    from contrastalign.engine import distributed as du
    from contrastalign.engine.checkpoint import load_checkpoint
    from contrastalign.engine.evaluate import gather_results, predict_split, run_robustness
    from contrastalign.engine.hooks import CheckpointHook, EvalHook, LoggingHook, ProgressHook, TrainVizHook
    from contrastalign.engine.levers import apply_channels_last, apply_compile, resolve_autocast
    from contrastalign.engine.optim import build_optimizer, build_scheduler
    from contrastalign.engine.run import (
        autocast_dtype,
        check_knobs,
        check_output_dir,
        loader_kwargs,
        resume_config_diff,
        seed_everything,
    )
    from contrastalign.engine.trainer import ResumableSampler, Trainer, check_resumable
    from contrastalign.evaluation.bootstrap import save_tables
    from contrastalign.evaluation.robustness import evaluate_setting, per_sample_path, write_metrics
    from contrastalign.evaluation.table import format_metrics_table
    from contrastalign.models.detector import build_detector
    from contrastalign.models.init import (
        INIT_FUSER,
        camera_branch,
        fuser_conv_key,
        init_camera_from,
        init_fuser_from_lidar,
        init_model_from,
    )
    from contrastalign.viz.logger import MultiLogger

    t_start = time.perf_counter()
    if out_dir is None or task_overrides is None:
        hc = HydraConfig.get()
        out_dir = hc.runtime.output_dir if out_dir is None else out_dir
        task_overrides = list(hc.overrides.task) if task_overrides is None else task_overrides
    out = Path(out_dir)
    task_overrides = list(task_overrides)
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
    settings = [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]
    threads = int(cfg.trainer.threads) or launcher_threads(_launcher_n_jobs())
    if threads > 0:
        torch.set_num_threads(threads)
    # Redrawn bars only clutter a log file or a cluster job's output (ProgressHook then prints
    # plain lines; the evaluation stays quiet).
    progress = bool(cfg.trainer.progress) and sys.stderr.isatty()
    info = du.init_distributed(str(cfg.device))
    logger = None
    finished = False
    try:
        seed_everything(int(cfg.seed), info.rank, bool(cfg.trainer.deterministic))
        if info.is_main:
            check_output_dir(out)
        config_yaml = OmegaConf.to_yaml(cfg, resolve=True)
        ckpt_dir = out / "checkpoints"
        resume = cfg.trainer.resume
        if resume == "auto":
            resume = str(ckpt_dir / "last.pt") if (ckpt_dir / "last.pt").exists() else None
        resume_state = None

        def compat_check(saved_yaml: str) -> list[str]:
            return resume_config_diff(saved_yaml, cfg)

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
                    + (
                        " (the fuser's conv then starts as below)"
                        if cfg.trainer.init_fuser == "lidar"
                        else ""
                    )
                )
            if cfg.trainer.init_fuser == "lidar":
                start, stop = init_fuser_from_lidar(model, init_state, str(cfg.trainer.init_from))
                if info.is_main:
                    echo(
                        f"trainer.init_fuser=lidar: {fuser_conv_key(model)} takes the LiDAR-only conv in its input channels "
                        f"[{start}, {stop}), zeros elsewhere: the model starts as the LiDAR-only one"
                    )
            del init_state
        if camera_state is not None:
            loaded = init_camera_from(model, camera_state, str(cfg.trainer.init_camera_from))
            del camera_state
            if info.is_main:
                echo(
                    f"trainer.init_camera_from={cfg.trainer.init_camera_from}: {len(loaded)} tensors of the camera "
                    f"branch ({', '.join(camera_branch(model))}) loaded"
                )
        autocast = resolve_autocast(str(cfg.trainer.autocast), info.device)
        if cfg.trainer.channels_last:
            apply_channels_last(model)
        if cfg.trainer.compile:
            apply_compile(model)
        optimizer = build_optimizer(model, float(cfg.trainer.lr), float(cfg.trainer.weight_decay))
        scheduler = build_scheduler(
            optimizer,
            float(cfg.trainer.lr),
            int(cfg.trainer.max_steps),
            float(cfg.trainer.pct_start),
            float(cfg.trainer.div_factor),
            float(cfg.trainer.final_div_factor),
        )
        sampler = ResumableSampler(train_set, info.world_size, info.rank, shuffle=True, seed=int(cfg.seed))
        val_set = build_dataset(cfg, "val", train=False) if cfg.trainer.eval_every > 0 else None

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

        hooks = []
        # EvalHook before CheckpointHook: a checkpoint at an evaluation step holds its best mAP.
        if val_set is not None:
            hooks.append(EvalHook(int(cfg.trainer.eval_every), periodic_eval, ckpt_dir / "best.pt"))
        hooks.append(CheckpointHook(ckpt_dir, int(cfg.trainer.checkpoint_every)))
        hooks.append(LoggingHook(int(cfg.trainer.log_every)))
        if int(cfg.logger.viz_every) > 0:
            hooks.append(TrainVizHook(int(cfg.logger.viz_every)))
        hooks.append(ProgressHook(disable=not (cfg.trainer.progress and info.is_main)))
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
            config_yaml=config_yaml,
            overrides=[o for o in task_overrides if not o.startswith("trainer.resume")],
            compat_check=compat_check,
        )
        if resume_state is not None:
            trainer.resume(resume, state=resume_state)

        if info.is_main:
            loggers = []
            if cfg.logger.tensorboard:
                from contrastalign.viz.tensorboard import TensorBoardLogger

                loggers.append(TensorBoardLogger(out / "tb"))
            if cfg.logger.rerun:
                from contrastalign.viz.rerun import RerunLogger

                loggers.append(RerunLogger(out / "recording.rrd", max_frames=10**9))
            logger = MultiLogger(loggers)
        trainer.logger = logger

        t_train = time.perf_counter()
        trainer.train()
        train_s = time.perf_counter() - t_train

        du.broadcast_module_state(model)
        model.eval()
        tables: dict = {}
        metrics = run_robustness(
            lambda b: model(b),
            cfg,
            settings,
            info.device,
            logger=logger,
            frames=int(cfg.logger.rerun_frames) if cfg.logger.rerun else 0,
            progress=progress,
            tables=tables,
        )
        if info.is_main:
            metrics["run"] = {
                "train_seconds": train_s,
                "total_seconds": time.perf_counter() - t_start,
                "steps": trainer.step,
                "world_size": info.world_size,
                "device": str(info.device),
                "overhead_fraction": trainer.timer.overhead_fraction(),
                "autocast": autocast,
                "channels_last": bool(cfg.trainer.channels_last),
                "compile": bool(cfg.trainer.compile),
                "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                "threads": torch.get_num_threads(),
            }
            write_metrics(metrics, out / "metrics.json")
            save_tables(tables, per_sample_path(out / "metrics.json"))
            if logger is not None:
                logger.log_hparams(_hparams(cfg), _final_metrics(metrics))
            echo("\n" + format_metrics_table(metrics))
            echo(f"\nrun directory : {out}")
            echo(f"metrics       : {out / 'metrics.json'}")
            if cfg.logger.rerun:
                echo(f"recording     : {out / 'recording.rrd'}   (view: rerun {out / 'recording.rrd'})")
            if cfg.logger.tensorboard:
                echo(f"tensorboard   : {out / 'tb'}   (view: tensorboard --logdir {out / 'tb'})")
            echo(f"wall time     : {time.perf_counter() - t_start:.0f} s (training {train_s:.0f} s)")
        del trainer
        finished = True
        return metrics
    finally:
        if logger is not None:
            # Also after a failure: what was logged up to it stays readable.
            logger.close()
        du.destroy(barrier=finished)


HPARAM_KEYS = ("fusion._target_", "tau", "k", "temperature", "seed", "trainer.lr", "trainer.max_steps")


def _hparams(cfg: DictConfig) -> dict:
    """The run's hyper-parameters for TensorBoard's HParams table (the fusion by class name)."""
    hp = {k: OmegaConf.select(cfg, k) for k in HPARAM_KEYS}
    return {
        k.replace("._target_", ""): (str(v).rsplit(".", 1)[-1] if k.endswith("_target_") else v)
        for k, v in hp.items()
    }


def _final_metrics(metrics: dict) -> dict:
    final = {"mAP": metrics["clean"]["mAP"], "NDS": metrics["clean"]["NDS"]}
    for kind in ("spatial", "temporal"):
        if "mean" in metrics["RCE"][kind]:
            final[f"RCE_{kind}"] = metrics["RCE"][kind]["mean"]
    return final


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    from contrastalign.engine.checkpoint import CheckpointError

    # Warnings go through the job logging too: on stderr as before, and into train.log.
    logging.captureWarnings(True)
    try:
        metrics = train(cfg)
    except (FloatingPointError, CheckpointError, FileNotFoundError, OSError, ValueError) as e:
        echo(f"{_prog()}: error: {e}", logging.ERROR)
        sys.exit(1)
    except RuntimeError as e:
        if "DataLoader worker" not in str(e):
            raise
        echo(
            f"{_prog()}: error: a data-loading worker died ({e}); this is most often the kernel's "
            "out-of-memory killer: lower trainer.num_workers or trainer.batch_size",
            logging.ERROR,
        )
        sys.exit(1)
    # The return value is what Hydra sweepers optimise: the clean mAP.
    return float(metrics["clean"]["mAP"]) if metrics and "clean" in metrics else None


def _prog() -> str:
    if os.environ.get("WORLD_SIZE", "1") != "1":
        return f"contrastalign-train (rank {os.environ.get('RANK', '?')})"
    return "contrastalign-train"


# Hydra options after which no job runs, or the run directory is not used.
_NO_RUN_DIR = {"-m", "--multirun", "-h", "--help", "--hydra-help", "-c", "--cfg", "-i", "--info", "-sc"}


def check_run_dir_override(argv: list[str]) -> str | None:
    """The error for an explicit ``hydra.run.dir=PATH`` (or, with ``-m``, ``hydra.sweep.dir=PATH``)
    that cannot be created, else None.

    Hydra would fail on it too, but only with a bare traceback of its ``mkdir``. Nothing is
    created: writability is probed with a temporary directory in the nearest existing ancestor.
    """
    multirun = bool({"-m", "--multirun"} & set(argv))
    if (_NO_RUN_DIR - {"-m", "--multirun"}) & set(argv) or any(
        a.startswith("--shell-completion") for a in argv
    ):
        return None
    key = "hydra.sweep.dir=" if multirun else "hydra.run.dir="
    dirs = [a.split("=", 1)[1] for a in argv if a.startswith(key)]
    if not dirs or "${" in dirs[-1]:
        return None
    path = Path(dirs[-1]).expanduser().absolute()
    if path.is_dir():
        return None
    what = f"choose another with {key}..."
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"output directory {path} cannot be created: {ancestor} is a file, not a directory; {what}"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".contrastalign-probe-", dir=ancestor))
    except OSError as e:
        return f"output directory {path} cannot be created in {ancestor} ({e.strerror or e}); {what}"
    return None


def main() -> None:
    if os.environ.get("RANK", "0") == "0":
        err = check_run_dir_override(sys.argv[1:])
        if err:
            print(f"{_prog()}: error: {err}", file=sys.stderr)
            sys.exit(1)
    _hydra_main()


if __name__ == "__main__":
    main()
