"""``contrastalign-train``: train, then evaluate under the configured noise settings.

    contrastalign-train                                   # demo preset, synthetic world, CPU
    contrastalign-train fusion=contrastalign k=8 tau=0.1
    contrastalign-train -cd sweeps -cn tau                # a multirun ablation (sweeps/tau.yaml)
    torchrun --standalone --nproc_per_node=8 -m contrastalign.train preset=nuscenes data=nuscenes data.root=/data/nuscenes

Output layout (the run directory, ``outputs/<date>/<time>`` or ``multirun/.../<job>``):
``checkpoints/{last,best}.pt``, ``metrics.json``, ``tb/``, ``recording.rrd``, ``.hydra/``.
"""

from __future__ import annotations

import os
import sys
import time
from datetime import datetime
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from contrastalign.config import register_configs

register_configs()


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


def train(cfg: DictConfig) -> dict:
    """The training job; returns the final metrics (rank 0) or {}."""
    import torch

    from contrastalign.data.dataset import build_dataset
    from contrastalign.data.misalign import parse_noise
    from contrastalign.engine import distributed as du
    from contrastalign.engine.hooks import CheckpointHook, EvalHook, LoggingHook, ProgressHook
    from contrastalign.engine.optim import build_optimizer, build_scheduler
    from contrastalign.engine.run import (
        autocast_dtype,
        check_knobs,
        check_output_dir,
        loader_kwargs,
        model_config_diff,
        seed_everything,
    )
    from contrastalign.engine.trainer import ResumableSampler, Trainer
    from contrastalign.evaluation.robustness import (
        evaluate_setting,
        predict_split,
        run_robustness,
        write_metrics,
    )
    from contrastalign.evaluation.table import format_metrics_table
    from contrastalign.models.detector import build_detector
    from contrastalign.viz.logger import MultiLogger

    t_start = time.perf_counter()
    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    check_knobs(cfg, list(hc.overrides.task))
    settings = [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]
    if cfg.trainer.threads > 0:
        torch.set_num_threads(int(cfg.trainer.threads))
    info = du.init_distributed(str(cfg.device))
    try:
        seed_everything(int(cfg.seed), info.rank, bool(cfg.trainer.deterministic))
        if info.is_main:
            check_output_dir(out)
        config_yaml = OmegaConf.to_yaml(cfg, resolve=True)

        train_set = build_dataset(cfg, "train")
        model = build_detector(cfg).to(info.device)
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

        logger = None
        if info.is_main:
            loggers = []
            if cfg.logger.tensorboard:
                from contrastalign.viz.tensorboard import TensorBoardLogger

                loggers.append(TensorBoardLogger(out / "tb"))
            if cfg.logger.rerun:
                from contrastalign.viz.rerun import RerunLogger

                loggers.append(RerunLogger(out / "recording.rrd", max_frames=10**9))
            logger = MultiLogger(loggers)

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
            from contrastalign.evaluation.robustness import _gather

            res = _gather(local)
            if not info.is_main:
                return {}
            m = evaluate_setting(res, with_breakdown=False)
            return {"mAP": m["mAP"], "NDS": m["NDS"]}

        ckpt_dir = out / "checkpoints"
        hooks = [CheckpointHook(ckpt_dir, int(cfg.trainer.checkpoint_every))]
        if val_set is not None:
            hooks.append(EvalHook(int(cfg.trainer.eval_every), periodic_eval, ckpt_dir / "best.pt"))
        hooks.append(LoggingHook(int(cfg.trainer.log_every)))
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
            autocast_dtype=autocast_dtype(str(cfg.trainer.autocast)),
            dist=info,
            logger=logger,
            hooks=hooks,
            config_yaml=config_yaml,
            overrides=[o for o in hc.overrides.task if not o.startswith("trainer.resume")],
            compat_check=lambda saved: model_config_diff(saved, cfg),
        )
        resume = cfg.trainer.resume
        if resume == "auto":
            resume = str(ckpt_dir / "last.pt") if (ckpt_dir / "last.pt").exists() else None
        if resume:
            trainer.resume(resume)
        t_train = time.perf_counter()
        trainer.train()
        train_s = time.perf_counter() - t_train

        model.eval()
        metrics = run_robustness(
            lambda b: model(b),
            cfg,
            settings,
            info.device,
            logger=logger,
            frames=int(cfg.logger.rerun_frames) if cfg.logger.rerun else 0,
            progress=bool(cfg.trainer.progress),
        )
        if info.is_main:
            metrics["run"] = {
                "train_seconds": train_s,
                "total_seconds": time.perf_counter() - t_start,
                "steps": trainer.step,
                "world_size": info.world_size,
                "device": str(info.device),
                "overhead_fraction": trainer.timer.overhead_fraction(),
            }
            write_metrics(metrics, out / "metrics.json")
            if logger is not None:
                hp = {
                    k: OmegaConf.select(cfg, k)
                    for k in (
                        "fusion._target_",
                        "tau",
                        "k",
                        "temperature",
                        "seed",
                        "trainer.lr",
                        "trainer.max_steps",
                    )
                }
                hp = {
                    k.replace("._target_", ""): (str(v).rsplit(".", 1)[-1] if k.endswith("_target_") else v)
                    for k, v in hp.items()
                }
                final = {"mAP": metrics["clean"]["mAP"], "NDS": metrics["clean"]["NDS"]}
                for kind in ("spatial", "temporal"):
                    if "mean" in metrics["RCE"][kind]:
                        final[f"RCE_{kind}"] = metrics["RCE"][kind]["mean"]
                logger.log_hparams(hp, final)
                logger.close()
            print("\n" + format_metrics_table(metrics))
            print(f"\nrun directory : {out}")
            print(f"metrics       : {out / 'metrics.json'}")
            if cfg.logger.rerun:
                print(f"recording     : {out / 'recording.rrd'}   (view: rerun {out / 'recording.rrd'})")
            if cfg.logger.tensorboard:
                print(f"tensorboard   : {out / 'tb'}   (view: tensorboard --logdir {out / 'tb'})")
            print(f"wall time     : {time.perf_counter() - t_start:.0f} s (training {train_s:.0f} s)")
        del trainer
        return metrics
    finally:
        du.destroy()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> float | None:
    from contrastalign.engine.checkpoint import CheckpointError

    try:
        metrics = train(cfg)
    except (FloatingPointError, CheckpointError, FileNotFoundError, OSError, ValueError) as e:
        print(f"contrastalign-train: error: {e}", file=sys.stderr)
        sys.exit(1)
    # The return value is what Hydra sweepers optimise: the clean mAP.
    return float(metrics["clean"]["mAP"]) if metrics and "clean" in metrics else None


def main() -> None:
    _hydra_main()


if __name__ == "__main__":
    main()
