"""``contrastalign-eval``: evaluate a checkpoint under noise settings; print a table, write metrics.json.

    contrastalign-eval checkpoint=outputs/2026-12-13/10-00-00/checkpoints/last.pt
    contrastalign-eval checkpoint=PATH noise=spatial noise.preset=graphbev_code
    contrastalign-eval checkpoint=PATH 'eval.noise=[clean,spatial:dong2023:5,temporal:3:lidar]' out=m.json
    torchrun --standalone --nproc_per_node=2 -m contrastalign.cli.evaluate checkpoint=PATH

``checkpoint``, ``out`` (default: ``<run dir>/eval/metrics.json``) and ``split`` (default val) are
this tool's arguments; every other argument is a Hydra override, applied on top of the overrides
the checkpoint was trained with. Overrides that would change the model are refused,
except the inference-only ``fusion.match_threshold`` and ``fusion.viz_score_threshold``. Where the
training overrides compose another model today (a default changed since training), the model
sections stored in the checkpoint are used, with a warning. Likewise its stored ``data`` and
``eval`` sections, where the recomposed ones differ (a sweep config's preset is not among the
stored overrides), under the user's own ``data.*``/``eval.*`` overrides: by default the
checkpoint is evaluated as its run evaluated it. A single ``noise=...`` group override evaluates
clean plus that setting; otherwise ``eval.noise`` is used. ``trainer.threads=N`` (N > 0) sets torch's
threads, as in training; the count used is recorded in the metrics' ``run.threads``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from omegaconf import OmegaConf

from contrastalign.cli import split_args
from contrastalign.config.compose import ConfigError, compose_config

OWN_ARGS = {"checkpoint": None, "out": None, "split": "val"}


def parse_args(argv: list[str]) -> tuple[dict, list[str]]:
    return split_args(argv, OWN_ARGS)


def checkpoint_config(state: dict, checkpoint: str, overrides: list[str], prog: str = "contrastalign-eval"):
    """The config to evaluate a loaded checkpoint with: its training overrides (less noise, eval
    and resume ones) plus ``overrides``. Overrides that change the model raise ``CheckpointError``;
    where today's defaults compose another model, the checkpoint's stored model sections win.
    The inference-only keys (``engine.run.INFERENCE_KEYS``, e.g. ``fusion.match_threshold``) may
    be overridden."""
    from contrastalign.engine.checkpoint import CheckpointError
    from contrastalign.engine.run import INFERENCE_KEYS, adopt_sections, model_config_diff

    saved = state.get("config", "")
    base = [o for o in state.get("overrides", []) if not o.startswith(("noise", "eval.", "trainer.resume"))]
    trained_cfg = compose_config(base)
    cfg = compose_config(base + overrides)
    diff = model_config_diff(OmegaConf.to_yaml(trained_cfg, resolve=True), cfg, ignore=INFERENCE_KEYS)
    if diff:
        raise CheckpointError(
            f"overrides change the model that {checkpoint} was trained as: {', '.join(diff)}; "
            "evaluate with the training config (data and noise overrides are fine)"
        )
    drift = model_config_diff(saved, cfg, ignore=INFERENCE_KEYS)
    if drift:
        # The training overrides compose to another model today (a default changed since, e.g.
        # view_transform): the checkpoint's own resolved config says what it was trained as.
        print(
            f"{prog}: warning: with today's defaults the training overrides of {checkpoint} "
            f"compose a different model ({', '.join(drift)}); using the checkpoint's stored values",
            file=sys.stderr,
        )
        inference = {
            k: OmegaConf.select(cfg, k) for k in INFERENCE_KEYS if OmegaConf.select(cfg, k) is not None
        }
        cfg = adopt_sections(cfg, saved)
        for key, value in inference.items():
            OmegaConf.update(cfg, key, value)
    return _stored_data(cfg, saved, overrides, checkpoint, prog)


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


STORED_SECTIONS = ("data", "eval")


def _stored_data(cfg, saved: str, overrides: list[str], checkpoint: str, prog: str):
    """``cfg`` with the checkpoint's stored ``data`` and ``eval`` sections where composing its
    training overrides gives others. A run of a sweep config (``-cd sweeps -cn robustness``)
    stores only its command-line overrides, not the sweep's ``preset: bench``: recomposed from the
    default config, it would be evaluated on the demo world and the demo's 32 val samples. The
    user's own ``data.*`` and ``eval.*`` overrides still apply; a ``data=...`` group override keeps
    the composed data section."""
    from contrastalign.engine.run import model_config_diff

    keys = [o.split("=", 1)[0].lstrip("+~") for o in overrides]
    sections = tuple(sec for sec in STORED_SECTIONS if sec not in keys)
    if not saved or not sections:
        return cfg
    mine = [k for k in keys if k.startswith(tuple(f"{sec}." for sec in sections))]

    def users(diff: str) -> bool:
        key = diff.split(" ", 1)[0]
        return any(key == k or key.startswith(k + ".") for k in mine)

    drift = [
        d
        for d in model_config_diff(saved, cfg, sections)
        if not users(d) and not d.startswith("data.cache_dir ")
    ]
    if not drift:
        return cfg
    print(
        f"{prog}: warning: the training overrides of {checkpoint} compose another data or eval "
        f"config than it was trained with ({', '.join(drift[:6])}{', ...' if len(drift) > 6 else ''}); "
        f"using the checkpoint's stored {' and '.join(sections)} sections (override their keys to change them)",
        file=sys.stderr,
    )
    # The cache is where this machine keeps rendered samples, not part of what was trained on.
    user = {
        k: OmegaConf.select(cfg, k) for k in [*mine, "data.cache_dir"] if OmegaConf.select(cfg, k) is not None
    }
    # Stored values over composed ones, key by key: a key added since training keeps its default.
    stored = OmegaConf.to_container(OmegaConf.create(saved), resolve=False)
    merged = OmegaConf.to_container(cfg, resolve=False)
    for sec in sections:
        if isinstance(stored.get(sec), dict):
            merged[sec] = OmegaConf.to_container(OmegaConf.merge(merged[sec], stored[sec]), resolve=False)
    cfg = OmegaConf.create(merged)
    for key, value in user.items():
        OmegaConf.update(cfg, key, value, force_add=True)
    return cfg


def evaluate_checkpoint(
    checkpoint: str, overrides: list[str], out: str | None = None, split: str = "val"
) -> dict:
    import torch

    from contrastalign.data.misalign import noise_from_config, parse_noise
    from contrastalign.engine import distributed as du
    from contrastalign.engine.checkpoint import load_checkpoint, load_model_state
    from contrastalign.evaluation.bootstrap import save_tables
    from contrastalign.evaluation.robustness import per_sample_path, run_robustness, write_metrics
    from contrastalign.evaluation.table import format_metrics_table
    from contrastalign.models.detector import build_detector

    state = load_checkpoint(checkpoint)
    cfg = checkpoint_config(state, checkpoint, overrides)
    threads = apply_threads(cfg)
    info = du.init_distributed(str(cfg.device))
    finished = False
    try:
        torch.manual_seed(int(cfg.seed))
        model = build_detector(cfg)
        load_model_state(model, state["model"], str(checkpoint))
        model.to(info.device).eval()
        if any(o.split("=", 1)[0] == "noise" for o in overrides):
            settings = [parse_noise("clean", seed=int(cfg.eval.seed)), noise_from_config(cfg.noise)]
        else:
            settings = [parse_noise(s, seed=int(cfg.eval.seed)) for s in cfg.eval.noise]
        # Redrawn bars only clutter a log file: show them on a terminal only.
        tables: dict = {}
        metrics = run_robustness(
            lambda b: model(b),
            cfg,
            settings,
            info.device,
            split=split,
            progress=sys.stderr.isatty(),
            tables=tables,
        )
        if info.is_main:
            out_path = (
                Path(out) if out else Path(checkpoint).resolve().parent.parent / "eval" / "metrics.json"
            )
            metrics["run"] = {
                "checkpoint": str(checkpoint),
                "step": int(state.get("step", -1)),
                "world_size": info.world_size,
                "threads": threads,
            }
            write_metrics(metrics, out_path)
            save_tables(tables, per_sample_path(out_path))
            print(format_metrics_table(metrics))
            print(f"\nmetrics: {out_path}")
        finished = True
        return metrics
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
        evaluate_checkpoint(own["checkpoint"], overrides, own["out"], own["split"])
    except (ConfigError, CheckpointError, OSError, ValueError) as e:
        prog = "contrastalign-eval"
        if os.environ.get("WORLD_SIZE", "1") != "1":
            prog += f" (rank {os.environ.get('RANK', '?')})"
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
