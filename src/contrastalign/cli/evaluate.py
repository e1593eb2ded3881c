"""``contrastalign-eval``: evaluate a checkpoint under noise settings; print a table, write metrics.json.

    contrastalign-eval checkpoint=outputs/2026-12-13/10-00-00/checkpoints/last.pt
    contrastalign-eval checkpoint=PATH noise=spatial noise.preset=graphbev_code
    contrastalign-eval checkpoint=PATH 'eval.noise=[clean,spatial:dong2023:5,temporal:3:lidar]' out=m.json
    torchrun --standalone --nproc_per_node=2 -m contrastalign.cli.evaluate checkpoint=PATH

    contrastalign-eval checkpoint=PATH results_json=results.json     # also the nuScenes results file
    contrastalign-eval checkpoint=PATH data=nuscenes data.root=/data/nuscenes data.version=v1.0-test \
        split=test results_json=submission.json                         # predictions only (no annotations)

Every evaluation gets a new directory, ``<training run>/eval/<date>_<time>/`` (``run_dir=DIR``
to choose it), holding ``metrics.json``, ``config.yaml`` (the resolved config used),
``overrides.yaml`` (these overrides and the checkpoint's training overrides), ``checkpoint.json``
(the file read, with its step and SHA-256) and ``eval.log`` (what it printed): a second evaluation
never overwrites the first. ``checkpoint``, ``out`` (a copy of metrics.json), ``split`` (default
val; ``test``, ``mini_train`` and ``mini_val`` for nuScenes), ``results_json`` (the clean setting's
predictions in the nuScenes results format; other settings beside it as
``<name>.<kind>_<setting>.json``) and ``run_dir`` are this tool's arguments. Several checkpoints:
one call each (``for c in A B; do contrastalign-eval checkpoint=$c; done``; README, "Why
contrastalign-eval is not a Hydra app"). Every other argument is a Hydra override of the
checkpoint's stored, resolved config (the config it was trained as,
``engine/run.py:checkpoint_config``): ``data.*``, ``eval.*``,
``noise.*``, the ``data=<option>`` and ``noise=<option>`` group overrides (which replace that
section by the option's), the inference-only ``fusion.match_threshold``,
``fusion.viz_score_threshold``, ``fusion.oracle`` and ``fusion.oracle_radius``,
``trainer.threads`` and ``device``; any other override is refused, naming it. By default the
checkpoint is evaluated as its run evaluated it. A single ``noise=...`` group override evaluates
clean plus that setting; otherwise ``eval.noise`` is used. ``trainer.threads=N`` (N > 0) sets torch's
threads, as in training; the count used is recorded in the metrics' ``run.threads``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
from datetime import datetime
from pathlib import Path

from omegaconf import OmegaConf

from contrastalign.cli import split_args
from contrastalign.config.compose import ConfigError
from contrastalign.logs import echo

OWN_ARGS = {"checkpoint": None, "out": None, "split": "val", "results_json": None, "run_dir": None}


def parse_args(argv: list[str]) -> tuple[dict, list[str]]:
    return split_args(argv, OWN_ARGS)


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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    own, overrides = parse_args(argv)
    if not own["checkpoint"]:
        print("contrastalign-eval: checkpoint=PATH is required (see --help)", file=sys.stderr)
        return 2
    from contrastalign.engine.checkpoint import CheckpointError

    try:
        evaluate_checkpoint(
            own["checkpoint"],
            overrides,
            own["out"],
            own["split"],
            results_json=own["results_json"],
            run_dir=own["run_dir"],
            log_file=True,
        )
    except (ConfigError, CheckpointError, OSError, ValueError) as e:
        prog = "contrastalign-eval"
        if os.environ.get("WORLD_SIZE", "1") != "1":
            prog += f" (rank {os.environ.get('RANK', '?')})"
        echo(f"{prog}: error: {e}", logging.ERROR)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
