"""Score a nuScenes results file with this library's metric against given ground truth.

    metrics = score_file("results.json", gts, split="val")

``gts`` is token -> {"gt": SampleGroundTruth (global frame), "night": bool} for every sample of
the split, in the split's order; ``engine/score.py:ground_truth`` builds it from a data config
(``contrastalign.score_results`` does both). The results file must cover exactly the split's
samples, as the devkit requires. Predictions keep the file's order, which decides between equal
scores as in the devkit (docs/evaluation.md, "Sample order and ties"). Returns the
``metrics.json`` dict of an evaluation (``evaluation/robustness.py``): the file's scores under
``clean``, no noise settings, and ``run`` naming the file and the split.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path

from contrastalign.evaluation.metrics import MetricInputError
from contrastalign.evaluation.nuscenes_results import read_results
from contrastalign.evaluation.robustness import evaluate_setting

__all__ = ["score_file"]


def score_file(
    results_json: str | os.PathLike,
    gts: Mapping[str, dict] | Callable[[], Mapping[str, dict]],
    split: str = "val",
    with_breakdown: bool = True,
    run: Mapping | None = None,
) -> dict:
    """The ``metrics.json`` dict of the results file ``results_json`` against ``gts`` (the
    ground truth of every sample of ``split``, see the module docstring; or a function returning
    it, called once the file has been read, so that a malformed file is refused first); ``run``
    adds entries (e.g. the data source and version) to the dict's ``run`` block."""
    path = Path(results_json)
    meta, predictions = read_results(path)
    if callable(gts):
        gts = gts()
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
        "run": {"results_json": str(path), "split": split, **dict(run or {}), "meta": meta},
    }
