"""``contrastalign-matches``: what an instance fusion's retrieval does under each noise setting.

    contrastalign-matches checkpoint=RUN/checkpoints/last.pt
    contrastalign-matches checkpoint=PATH 'eval.noise=[clean,spatial:graphbev_code,temporal:3]' out=m.json

Runs the checkpoint over the split (default val) once per setting of ``eval.noise`` (default:
clean, ``spatial:graphbev_code`` and ``temporal:3``, the issue's two target settings) and prints,
per setting, the statistics of ``evaluation/matches.py``: proposal recall of each branch, how
many LiDAR proposals found a camera match, how far away, whether it was simply the nearest
camera proposal, whether the candidates held the object's camera counterpart, and whether the
match is on the same object (``fusion=contrastalign`` or ``contrastalign_local``). ``checkpoint``,
``out``, ``run_dir``, ``split`` and ``radius`` (metres, default 2) are this tool's arguments;
every other argument is a Hydra override, as for ``contrastalign-eval``.

Like ``contrastalign-eval``, each call writes a new directory (``<run>/eval/<date>_<time>/``, or
``run_dir=DIR``) that no later call reuses: ``matches.json`` with the record of what ran
(``config.yaml``, ``overrides.yaml``, ``checkpoint.json``). ``out=PATH`` writes a copy of
``matches.json`` there too.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from contrastalign.cli import split_args
from contrastalign.config.compose import ConfigError

OWN_ARGS = {"checkpoint": None, "out": None, "run_dir": None, "split": "val", "radius": "2.0"}
DEFAULT_NOISE = ["clean", "spatial:graphbev_code", "temporal:3"]
PROG = "contrastalign-matches"
# The fusions whose viz["instances"] hold retrieval matches.
MATCHING_FUSIONS = ("ContrastAlignFusion", "ContrastAlignLocalFusion")


def parse_args(argv: list[str]) -> tuple[dict, list[str]]:
    return split_args(argv, OWN_ARGS)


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

    from contrastalign.cli.evaluate import apply_threads, eval_run_dir, write_record
    from contrastalign.data.dataset import build_dataset
    from contrastalign.data.misalign import Corrupt, parse_noise
    from contrastalign.engine.checkpoint import CheckpointError, load_checkpoint, load_model_state
    from contrastalign.engine.evaluate import predict_split
    from contrastalign.engine.run import checkpoint_config
    from contrastalign.evaluation.matches import sample_match_counts, summarize
    from contrastalign.models.detector import build_detector

    state = load_checkpoint(checkpoint)
    if not any(o.split("=", 1)[0] == "eval.noise" for o in overrides):
        overrides = [*overrides, "eval.noise=[" + ",".join(DEFAULT_NOISE) + "]"]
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    own, overrides = parse_args(argv)
    if not own["checkpoint"]:
        print(f"{PROG}: checkpoint=PATH is required (see --help)", file=sys.stderr)
        return 2
    from contrastalign.engine.checkpoint import CheckpointError
    from contrastalign.evaluation.matches import format_match_table

    try:
        radius = float(own["radius"])
        stats, record_dir = match_statistics(
            own["checkpoint"], overrides, own["out"], own["split"], radius, own["run_dir"]
        )
    except (ConfigError, CheckpointError, OSError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    print(format_match_table(stats))
    print(f"\nmatch statistics: {record_dir / 'matches.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
