"""One evaluation over a list of noise settings: metrics per setting, breakdowns, RCE.

Writes ``metrics.json`` of this shape::

    {"clean": {"mAP", "NDS", "per_class": {cls: {"AP", "ATE", "ASE", "AOE", "AVE", "AAE", ...}},
               "tp_errors", "ap_by_threshold", "breakdown": {"distance", "size", "lighting"},
               "num_samples", "setting"},
     "spatial": {"<setting>": {...same...}}, "temporal": {"<setting>": {...}},
     "RCE": {"spatial": {"<setting>": float, "mean": float}, "temporal": {...}},
     "skipped": {"<setting>": "reason"}}

RCE = (mAP_clean - mAP_noisy) / mAP_clean (Dong et al. 2023). ``mean`` is the mean over the
settings of a 1..5 severity series (``dong2023_s*``, ``*_lag_s*``); when a kind has no such
series, it is the mean over all its settings.

The loop that predicts the settings and fills this dict is ``engine/evaluate.py:run_robustness``;
this module scores given results and imports NumPy and ``evaluation/`` only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection
from pathlib import Path

import numpy as np

from contrastalign.evaluation.breakdown import breakdown_metrics
from contrastalign.evaluation.metrics import evaluate

__all__ = [
    "evaluate_setting",
    "rce",
    "add_rce",
    "write_metrics",
    "per_sample_path",
]


def per_sample_path(metrics_path: str | Path) -> Path:
    """Where an evaluation's per-sample match tables (``evaluation/bootstrap.py``) sit beside its
    metrics file: ``per_sample.npz`` beside ``metrics.json``, ``NAME.per_sample.npz`` beside
    ``NAME.json``."""
    p = Path(metrics_path)
    return p.with_name("per_sample.npz") if p.name == "metrics.json" else p.with_suffix(".per_sample.npz")


def evaluate_setting(results: dict[str, dict], with_breakdown: bool = True) -> dict:
    """One setting's entry of metrics.json from token -> {"gt", "pred", "night"} results (global
    frame, in the order that breaks score ties)."""
    gts = {t: r["gt"] for t, r in results.items()}
    preds = {t: r["pred"] for t, r in results.items()}
    out = evaluate(gts, preds).to_dict()
    if with_breakdown:
        out["breakdown"] = breakdown_metrics(gts, preds, {t: r["night"] for t, r in results.items()})
    out["num_samples"] = len(results)
    return out


def rce(clean_map: float, noisy_map: float) -> float:
    """Relative corruption error (Dong et al. 2023); NaN when the clean mAP is 0."""
    return (clean_map - noisy_map) / clean_map if clean_map > 0 else math.nan


def add_rce(metrics: dict, graded_names: Collection[str]) -> dict:
    """Fill ``metrics["RCE"]`` from its ``clean``, ``spatial`` and ``temporal`` entries: each
    setting's RCE, and per kind the ``mean`` over the settings named in ``graded_names`` (a 1..5
    severity series), or over all its settings when it has none of them. Returns ``metrics``."""
    clean_map = metrics["clean"]["mAP"]
    for kind in ("spatial", "temporal"):
        series = {}
        for name, entry in metrics[kind].items():
            metrics["RCE"][kind][name] = rce(clean_map, entry["mAP"])
            series[name] = metrics["RCE"][kind][name]
        graded = [v for n, v in series.items() if n in graded_names]
        pool = graded if graded else list(series.values())
        if pool:
            metrics["RCE"][kind]["mean"] = float(np.nanmean(pool)) if np.isfinite(pool).any() else math.nan
    return metrics


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def write_metrics(metrics: dict, path: str | Path) -> Path:
    """Write metrics.json atomically (NaN written as NaN, as Python's json does)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_jsonable(metrics), indent=2, sort_keys=False))
    tmp.replace(path)
    return path
