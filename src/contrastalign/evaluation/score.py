"""Score a nuScenes results file with this library's metric (``contrastalign-score``).

    metrics = score_results("results.json", data_cfg, split="val")

``data_cfg`` is a composed ``data`` node (``data=nuscenes`` with ``root`` and ``version``, or
``data=synthetic``). The ground truth of every sample of ``split`` is built in the global frame:
for nuScenes from the tables alone (``NuScenesSource.ground_truth``, as the devkit's ``load_gt``
reads them, without a sensor file); for the synthetic world from its samples. The results file
must cover exactly the split's samples, as the devkit requires. Predictions keep the file's
order, which decides between equal scores as in the devkit (docs/evaluation.md, "Sample order
and ties"). Returns the ``metrics.json`` dict of an evaluation (``evaluation/robustness.py``):
the file's scores under ``clean``, no noise settings, and ``run`` naming the file and the split.
"""

from __future__ import annotations

import os
from pathlib import Path

from contrastalign.evaluation.metrics import MetricInputError, SampleGroundTruth
from contrastalign.evaluation.nuscenes_results import read_results
from contrastalign.evaluation.robustness import evaluate_setting

__all__ = ["ground_truth", "score_results"]


def ground_truth(data_cfg, split: str) -> dict[str, dict]:
    """token -> {"gt": SampleGroundTruth (global frame), "night": bool} for every sample of
    ``split``, in the split's order. Raises ``MetricInputError`` for a split without annotations
    (v1.0-test)."""
    name = str(data_cfg.name)
    out: dict[str, dict] = {}
    if name == "nuscenes":
        from contrastalign.data.nuscenes import NuScenesSource

        source = NuScenesSource.from_config(data_cfg, split)
        if not source.has_annotations:
            raise MetricInputError(
                f"{source.root / source.version} has no annotations (the test split): a results file for it "
                "can only be scored by the nuScenes evaluation server"
            )
        for i, token in enumerate(source.sample_tokens):
            out[token] = {"gt": SampleGroundTruth(**source.ground_truth(i)), "night": source.night(i)}
        return out
    from contrastalign.data.dataset import build_source

    source = build_source(data_cfg, split)
    for i in range(len(source)):
        sample = source[i]
        out[sample.token] = {
            "gt": SampleGroundTruth.from_sample(sample, frame="global"),
            "night": sample.night,
        }
    return out


def score_results(
    results_json: str | os.PathLike,
    data_cfg=None,
    split: str = "val",
    with_breakdown: bool = True,
    *,
    root: str | os.PathLike | None = None,
    version: str = "auto",
) -> dict:
    """The ``metrics.json`` dict of the results file ``results_json`` on ``split`` of the data
    that ``data_cfg`` describes (see the module docstring), or, without ``data_cfg``, of the
    nuScenes dataset at ``root`` (``version``: its version folder, ``auto`` = the only one)."""
    if data_cfg is None:
        if root is None:
            raise ValueError("score_results needs data_cfg (a composed data config) or root=NUSCENES_FOLDER")
        from contrastalign.config.compose import compose_config

        data_cfg = compose_config(["data=nuscenes"]).data
        data_cfg.root, data_cfg.version = str(root), str(version)  # any path, no override quoting
    path = Path(results_json)
    meta, predictions = read_results(path)
    gts = ground_truth(data_cfg, split)
    extra = [t for t in predictions if t not in gts]
    missing = [t for t in gts if t not in predictions]
    if extra or missing:
        raise MetricInputError(
            f"results file {path} must cover exactly the {len(gts)} samples of split {split!r} (as the devkit "
            f"requires): {len(missing)} of them have no entry (e.g. {missing[:3]}), and {len(extra)} entries are "
            f"not in the split (e.g. {extra[:3]}); check split= and data.version, or write the results "
            "for the whole split (eval.max_samples=null)"
        )
    # The file's order: between equal scores the devkit matches the later-listed prediction first.
    results = {t: {"gt": gts[t]["gt"], "pred": p, "night": gts[t]["night"]} for t, p in predictions.items()}
    entry = evaluate_setting(results, with_breakdown=with_breakdown)
    entry["setting"] = "clean"
    return {
        "clean": entry,
        "spatial": {},
        "temporal": {},
        "RCE": {"spatial": {}, "temporal": {}},
        "skipped": {},
        "run": {
            "results_json": str(path),
            "split": split,
            "data": str(data_cfg.name),
            "version": str(data_cfg.get("version", "")),
            "meta": meta,
        },
    }
