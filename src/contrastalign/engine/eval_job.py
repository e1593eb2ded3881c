"""Evaluating a trained checkpoint: the jobs behind ``contrastalign-eval`` and
``contrastalign-matches``.

Each call gets a new record directory (``eval_run_dir``: ``<run>/eval/<date>_<time>/``) holding
what ran (``write_record``: ``config.yaml``, ``overrides.yaml``, ``checkpoint.json`` with the
file's SHA-256) beside what it measured (``metrics.json`` and ``per_sample.npz``, or
``matches.json``), so that a second evaluation never overwrites the first. The config is the
checkpoint's own (``engine/run.py:checkpoint_config``).
"""

from __future__ import annotations

import hashlib
import json
import sys
from datetime import datetime
from pathlib import Path

from omegaconf import OmegaConf

from contrastalign.logs import echo

__all__ = [
    "evaluate_checkpoint",
    "match_statistics",
    "eval_run_dir",
    "write_record",
    "results_paths",
    "predictions_only",
    "apply_threads",
    "DEFAULT_MATCH_NOISE",
    "MATCHING_FUSIONS",
]

# contrastalign-matches' settings unless eval.noise is given: clean and the two target settings.
DEFAULT_MATCH_NOISE = ["clean", "spatial:graphbev_code", "temporal:3"]
# The fusions whose viz["instances"] hold retrieval matches.
MATCHING_FUSIONS = ("ContrastAlignFusion", "ContrastAlignLocalFusion")


def apply_threads(cfg) -> int:
    """Set torch's intra-op threads to ``trainer.threads`` where it is > 0 (the checkpoint's
    training value unless overridden; 0 leaves torch's default) and return the count in use.
    Two evaluations side by side on 2 cores with torch's default of 2 threads each make their
    OpenMP threads wait on each other, several times slower than 1 thread each."""
    import torch

    threads = int(cfg.trainer.threads)
    if threads > 0:
        torch.set_num_threads(threads)
    return torch.get_num_threads()


def eval_run_dir(checkpoint: str | Path, run_dir: str | Path | None = None) -> Path:
    """A new directory for one evaluation: ``run_dir`` if given (refused if it already holds
    an evaluation), else ``<training run>/eval/<date>_<time>`` beside the run's ``checkpoints/``
    (or beside the checkpoint file), with ``_1``, ``_2``, ... appended when that name is taken,
    so that a second evaluation never overwrites the first."""
    if run_dir is not None:
        path = Path(run_dir)
        if (path / "metrics.json").exists() or (path / "config.yaml").exists():
            raise OSError(f"run_dir={path} already holds an evaluation; choose a new directory")
        path.mkdir(parents=True, exist_ok=True)
        return path
    ckpt = Path(checkpoint).resolve()
    base = (ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent) / "eval"
    stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    base.mkdir(parents=True, exist_ok=True)
    for n in range(1000):
        path = base / (stamp if n == 0 else f"{stamp}_{n}")
        try:
            path.mkdir()  # atomic: two evaluations started in the same second get two directories
            return path
        except FileExistsError:
            continue
    raise OSError(f"could not create a new evaluation directory under {base}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_record(run_dir: Path, cfg, state: dict, checkpoint: str, overrides: list[str], own: dict) -> None:
    """What an evaluation ran: ``config.yaml`` (the resolved config it used),
    ``overrides.yaml`` (this command's overrides and arguments, and the checkpoint's training
    overrides they were applied to) and ``checkpoint.json`` (the file read: path, step, size,
    modification time, SHA-256)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    record = {
        "overrides": list(overrides),
        "arguments": {k: v for k, v in own.items() if v is not None},
        "checkpoint_overrides": list(state.get("overrides", [])),
    }
    (run_dir / "overrides.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(record)))
    p = Path(checkpoint).resolve()
    info = {
        "path": str(p),
        "step": int(state.get("step", -1)),
        "size_bytes": p.stat().st_size,
        "modified": datetime.fromtimestamp(p.stat().st_mtime).isoformat(timespec="seconds"),
        "sha256": _sha256(p),
    }
    (run_dir / "checkpoint.json").write_text(json.dumps(info, indent=2) + "\n")


def results_paths(results_json: str | Path, settings) -> dict[str, Path]:
    """Where each setting's predictions go: the clean setting at ``results_json``, every other
    one beside it as ``<stem>.<kind>_<name>.json``."""
    p = Path(results_json)
    return {
        s.name: p if s.kind == "clean" else p.with_name(f"{p.stem}.{s.kind}_{s.name}{p.suffix or '.json'}")
        for s in settings
    }


def predictions_only(cfg, split: str) -> bool:
    """True where there is nothing to score: the nuScenes test split (v1.0-test has no annotations)."""
    if split == "test":
        return True
    if str(cfg.data.name) == "nuscenes":
        from contrastalign.data.nuscenes import resolve_version

        root = Path(str(cfg.data.root)).expanduser()
        return root.is_dir() and resolve_version(root, str(cfg.data.version)) == "v1.0-test"
    return False


def evaluate_checkpoint(
    checkpoint: str,
    overrides: list[str],
    out: str | None = None,
    split: str = "val",
    results_json: str | None = None,
    run_dir: str | None = None,
    log_file: bool = False,
) -> dict:
    """Evaluate ``checkpoint`` (with ``overrides``) on ``split``, in a new run directory
    (``eval_run_dir``) holding ``metrics.json`` and the record of the run (``write_record``);
    ``out`` gets a copy of the metrics, ``results_json`` the nuScenes results file of each
    setting (``results_paths``). On a split without annotations only the results files are
    written. ``log_file``: what the evaluation prints also goes to ``<run dir>/eval.log`` (the
    CLI sets it). Returns the metrics (rank 0; {} on other ranks and without annotations)."""
    from contrastalign.api import Detector, detector_config
    from contrastalign.data.misalign import noise_from_config, parse_noise
    from contrastalign.engine import distributed as du
    from contrastalign.engine.evaluate import run_robustness
    from contrastalign.evaluation.bootstrap import save_tables
    from contrastalign.evaluation.nuscenes_results import write_results
    from contrastalign.evaluation.robustness import per_sample_path, write_metrics
    from contrastalign.evaluation.table import format_metrics_table

    state, cfg = detector_config(checkpoint, overrides)
    only_predict = predictions_only(cfg, split)
    if only_predict and not results_json:
        raise ValueError(
            f"split={split} of {cfg.data.get('version', cfg.data.name)} has no annotations, so there is nothing to "
            "score: pass results_json=PATH to write the predictions (the nuScenes server scores test submissions)"
        )
    threads = apply_threads(cfg)
    info = du.init_distributed(str(cfg.device))
    finished = False
    try:
        record_dir = None
        if info.is_main:
            record_dir = eval_run_dir(checkpoint, run_dir)
            if log_file:
                from contrastalign.logs import configure

                configure(record_dir / "eval.log")
            own = {"checkpoint": str(checkpoint), "out": out, "split": split, "results_json": results_json}
            write_record(record_dir, cfg, state, checkpoint, overrides, own)
        det = Detector.from_state(state, cfg, info.device, str(checkpoint))
        del state
        if any(o.split("=", 1)[0] == "noise" for o in overrides):
            settings = [parse_noise("clean", seed=int(cfg.eval.seed)), noise_from_config(cfg.noise)]
        else:
            settings = [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]
        paths = results_paths(results_json, settings) if results_json else {}

        def on_results(setting, results: dict) -> None:
            # Dataset order, as the metric saw them: the file then scores as the run did.
            path = write_results(
                paths[setting.name], {t: r["pred"] for t, r in results.items()}, det.results_meta
            )
            echo(f"results ({setting.name}, {len(results)} samples): {path}")

        # Redrawn bars only clutter a log file: show them on a terminal only.
        tables: dict = {}
        metrics = run_robustness(
            det,
            cfg,
            settings,
            info.device,
            split=split,
            progress=sys.stderr.isatty(),
            on_results=on_results if results_json else None,
            score=not only_predict,
            tables=tables,
        )
        if info.is_main and not only_predict:
            metrics["run"] = {
                "checkpoint": str(checkpoint),
                "step": det.step,
                "world_size": info.world_size,
                "threads": threads,
                "run_dir": str(record_dir),
            }
            if results_json:
                metrics["run"]["results_json"] = {k: str(v) for k, v in paths.items()}
            write_metrics(metrics, record_dir / "metrics.json")
            save_tables(tables, per_sample_path(record_dir / "metrics.json"))
            if out:
                write_metrics(metrics, out)
                save_tables(tables, per_sample_path(out))
            echo(format_metrics_table(metrics))
            echo(f"\nmetrics: {Path(out) if out else record_dir / 'metrics.json'}")
        if info.is_main:
            echo(f"evaluation record: {record_dir}")
        finished = True
        return metrics if not only_predict else {}
    finally:
        # After a failure, do not wait for ranks that may be blocked in a collective.
        du.destroy(barrier=finished)


def match_statistics(
    checkpoint: str,
    overrides: list[str],
    out: str | None = None,
    split: str = "val",
    radius: float = 2.0,
    run_dir: str | None = None,
) -> tuple[dict[str, dict], Path]:
    """Setting name -> ``evaluation.matches.summarize`` dict, and the new evaluation directory
    whose ``matches.json`` holds it (also copied to ``out``)."""
    import torch

    from contrastalign.data.dataset import build_dataset
    from contrastalign.data.misalign import Corrupt, parse_noise
    from contrastalign.engine.checkpoint import CheckpointError, load_checkpoint, load_model_state
    from contrastalign.engine.evaluate import predict_split
    from contrastalign.engine.run import checkpoint_config
    from contrastalign.evaluation.matches import sample_match_counts, summarize
    from contrastalign.models.detector import build_detector

    state = load_checkpoint(checkpoint)
    if not any(o.split("=", 1)[0] == "eval.noise" for o in overrides):
        overrides = [*overrides, "eval.noise=[" + ",".join(DEFAULT_MATCH_NOISE) + "]"]
    cfg = checkpoint_config(state, checkpoint, overrides)
    if not str(cfg.fusion.get("_target_", "")).endswith(MATCHING_FUSIONS):
        raise CheckpointError(
            f"{checkpoint} is a fusion={cfg.fusion._target_.rsplit('.', 1)[-1]} model; "
            "contrastalign-matches reads an instance fusion's matches (fusion=contrastalign or contrastalign_local)"
        )
    apply_threads(cfg)
    record_dir = eval_run_dir(checkpoint, run_dir)
    write_record(
        record_dir,
        cfg,
        state,
        checkpoint,
        overrides,
        {"checkpoint": checkpoint, "out": out, "split": split, "radius": radius, "run_dir": run_dir},
    )
    torch.manual_seed(int(cfg.seed))
    model = build_detector(cfg)
    load_model_state(model, state["model"], str(checkpoint))
    model.eval()
    stats: dict[str, dict] = {}
    for spec in cfg.eval.noise:
        setting = parse_noise(str(spec), seed=int(cfg.eval.seed))
        counts: list[dict] = []

        def predictor(batch, counts=counts):
            dets, aux = model(batch)
            for i, entry in enumerate(aux["viz"]["instances"]):
                gt, cp = batch.gt_boxes[i].numpy(), batch.counterparts(i).numpy()
                counts.append(sample_match_counts(entry, gt, radius, cp))
            return dets, aux

        corruption = None if setting.kind == "clean" else Corrupt(setting)
        dataset = build_dataset(cfg, split, train=False, corruption=corruption)
        with torch.no_grad():
            predict_split(
                predictor,
                dataset,
                torch.device("cpu"),
                batch_size=int(cfg.eval.batch_size),
                num_workers=int(cfg.eval.num_workers),
                max_samples=cfg.eval.max_samples,
                first_sample=int(cfg.eval.first_sample),
                progress=sys.stderr.isatty(),
                desc=setting.name,
            )
        stats["clean" if setting.kind == "clean" else f"{setting.kind}/{setting.name}"] = summarize(counts)
    text = json.dumps({"checkpoint": str(checkpoint), "radius_m": radius, "settings": stats}, indent=2)
    (record_dir / "matches.json").write_text(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
    return stats, record_dir
