"""Score a nuScenes results file against the data a config describes (``contrastalign-score``).

    metrics = score_results("results.json", data_cfg, split="val")

``data_cfg`` is a composed ``data`` node (``data=nuscenes`` with ``root`` and ``version``, or
``data=synthetic``). The ground truth of every sample of ``split`` is built in the global frame:
for nuScenes from the tables alone (``NuScenesSource.ground_truth``, as the devkit's ``load_gt``
reads them, without a sensor file); for the synthetic world from its samples. The scoring itself
is ``evaluation/score.py:score_file`` (coverage check, file order, the metrics.json dict).
"""

from __future__ import annotations

import os

from contrastalign.evaluation.metrics import MetricInputError, SampleGroundTruth
from contrastalign.evaluation.score import score_file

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
    run = {"data": str(data_cfg.name), "version": str(data_cfg.get("version", ""))}
    # The ground truth is built once the file has been read (a malformed one is refused first).
    return score_file(
        results_json, lambda: ground_truth(data_cfg, split), split, with_breakdown=with_breakdown, run=run
    )
