"""Paired bootstrap intervals on mAP differences and RCE ratios, resampling val samples.

The nuScenes mAP is not a sum over samples, but its matching is: a prediction is a true
positive at a threshold or not depending only on its own sample's GT and the predictions of that
sample scored above it. So the matching is done once (``match_table``), and a bootstrap
replicate, a multiset of samples drawn with replacement, only re-weights it: each prediction and
each GT box counts as often as its sample was drawn, and the precision/recall curve is
accumulated over the drawn copies of the predictions in the metric's order (``bootstrap_map``).
That is exactly the metric on the resampled set, renamed copies and all, except where two
samples' scores tie exactly (``tests/evaluation/test_bootstrap.py`` checks it against
``metrics.evaluate``).

A comparison is *paired*: the two models' tables are indexed by the same sample tokens, and
every replicate draws the same samples for both, so what the interval reflects is how the
difference depends on which samples were evaluated, not the two models' separate noise. It does
not cover the spread between training runs (the report shows that as the std over seeds).

Imports NumPy and this package's metric only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from contrastalign.classes import CLASSES
from contrastalign.evaluation.metrics import (
    NUM_RECALL_POINTS,
    DetectionConfig,
    SampleGroundTruth,
    SamplePredictions,
    _collect,
    _match_class,
)

__all__ = [
    "MatchTable",
    "match_table",
    "bootstrap_weights",
    "bootstrap_map",
    "interval",
    "save_tables",
    "load_tables",
]


@dataclass(frozen=True)
class MatchTable:
    """One evaluation's matching, enough to recompute its mAP on any re-weighting of its samples.

    tokens: (S,) sample tokens; pred_sample (P,) int index into them; pred_label (P,) int;
    pred_score (P,) float; pred_tp (P, T) bool, a true positive at each of ``thresholds``;
    gt_count (S, C) int, the evaluated GT boxes per sample and class; min_recall, min_precision:
    the AP's clipping (the devkit's 0.1 and 0.1).
    """

    tokens: np.ndarray
    pred_sample: np.ndarray
    pred_label: np.ndarray
    pred_score: np.ndarray
    pred_tp: np.ndarray
    gt_count: np.ndarray
    thresholds: tuple[float, ...]
    min_recall: float = 0.1
    min_precision: float = 0.1

    def aligned(self, tokens: Sequence[str]) -> MatchTable:
        """This table with its samples in the order of ``tokens`` (the same set)."""
        tokens = np.asarray(tokens)
        if set(tokens.tolist()) != set(self.tokens.tolist()) or len(tokens) != len(self.tokens):
            missing = sorted(set(tokens.tolist()) ^ set(self.tokens.tolist()))[:3]
            raise ValueError(
                f"paired bootstrap: the two evaluations cover different samples (e.g. {missing}); "
                "evaluate both models on the same val samples"
            )
        where = {t: i for i, t in enumerate(self.tokens.tolist())}
        perm = np.array([where[t] for t in tokens.tolist()], dtype=np.int64)  # new -> old
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))  # old -> new
        return MatchTable(
            tokens,
            inv[self.pred_sample],
            self.pred_label,
            self.pred_score,
            self.pred_tp,
            self.gt_count[perm],
            self.thresholds,
            self.min_recall,
            self.min_precision,
        )


def match_table(
    ground_truth: Mapping[str, SampleGroundTruth],
    predictions: Mapping[str, SamplePredictions],
    config: DetectionConfig | None = None,
) -> MatchTable:
    """The matching behind ``metrics.evaluate(ground_truth, predictions, config)``."""
    cfg = config if config is not None else DetectionConfig()
    cfg.validate()
    ev = _collect(ground_truth, predictions, cfg)
    tokens = np.asarray(ev.tokens, dtype=np.str_)
    samples, labels, scores, tps = [], [], [], []
    gt_count = np.zeros((len(tokens), len(CLASSES)), dtype=np.int64)
    np.add.at(gt_count, (ev.gt_sample, ev.gt_labels), 1)
    for cid in range(len(CLASSES)):
        order, p_idx, g_idx, matches = _match_class(ev, cid, cfg.dist_ths)
        if len(p_idx) == 0:
            continue
        rows = p_idx[order]
        samples.append(ev.pred_sample[rows])
        labels.append(np.full(len(rows), cid, dtype=np.int64))
        scores.append(ev.pred_scores[rows])
        tps.append(np.stack([matches[th] >= 0 for th in cfg.dist_ths], 1))

    def cat(xs, empty):
        return np.concatenate(xs) if xs else empty

    return MatchTable(
        tokens=tokens,
        pred_sample=cat(samples, np.zeros(0, np.int64)),
        pred_label=cat(labels, np.zeros(0, np.int64)),
        pred_score=cat(scores, np.zeros(0)),
        pred_tp=cat(tps, np.zeros((0, len(cfg.dist_ths)), bool)),
        gt_count=gt_count,
        thresholds=tuple(float(t) for t in cfg.dist_ths),
        min_recall=float(cfg.min_recall),
        min_precision=float(cfg.min_precision),
    )


def bootstrap_weights(n_samples: int, replicates: int, seed: int = 0) -> np.ndarray:
    """(R, S) int: how often each sample is drawn in each of R resamples (with replacement)."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(n_samples, np.full(n_samples, 1.0 / n_samples), size=replicates).astype(np.int64)


def bootstrap_map(table: MatchTable, weights: np.ndarray) -> np.ndarray:
    """(R,) mAP of the table's evaluation under each row of integer sample weights (R, S).

    A row of ones gives the metric's mAP; a 0/1 row, the mAP of that subset of samples; a row of
    multiplicities, the mAP of the samples repeated that often (each prediction's copies are
    adjacent in the score order, as in the metric unless two samples' scores tie exactly).
    Per class and threshold the predictions are taken in the metric's order (score descending),
    and AP is the devkit's (101 recall points, precision interpolated with ``right=0``, clipped
    at ``min_precision`` above ``min_recall``).
    """
    W = np.asarray(weights)
    if W.ndim == 1:
        W = W[None]
    if not np.issubdtype(W.dtype, np.integer):
        if not np.all(W == np.round(W)) or np.any(W < 0):
            raise ValueError("bootstrap_map: sample weights must be non-negative integers (draw counts)")
        W = W.astype(np.int64)
    R, n_cls, n_th = len(W), table.gt_count.shape[1], len(table.thresholds)
    ap = np.zeros((R, n_cls, n_th))
    rec_interp = np.linspace(0, 1, NUM_RECALL_POINTS)
    first = round(100 * table.min_recall) + 1
    npos_all = W @ table.gt_count  # (R, C)
    for cid in range(n_cls):
        rows = np.flatnonzero(table.pred_label == cid)  # already in the metric's order
        if len(rows) == 0:
            continue
        flags = table.pred_tp[rows]  # (P_c, T)
        for r in range(R):
            npos = npos_all[r, cid]
            if npos == 0:
                continue
            f = np.repeat(flags, W[r, table.pred_sample[rows]], axis=0)  # the drawn copies, in order
            tp = np.cumsum(f, axis=0)
            fp = np.cumsum(~f, axis=0)
            for t in range(n_th):
                if len(f) == 0 or tp[-1, t] == 0:
                    continue  # no match: the devkit's no_predictions curve, AP 0
                prec = tp[:, t] / (tp[:, t] + fp[:, t])
                p = np.interp(rec_interp, tp[:, t] / npos, prec, right=0)[first:] - table.min_precision
                ap[r, cid, t] = np.mean(np.maximum(p, 0)) / (1.0 - table.min_precision)
    return ap.mean(axis=2).mean(axis=1)


def interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates (NaN-free ones), e.g. (2.5 %, 97.5 %)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2
    return float(np.quantile(v, a)), float(np.quantile(v, 1 - a))


# ----------------------------------------------------------------------------- files
_FIELDS = ("tokens", "pred_sample", "pred_label", "pred_score", "pred_tp", "gt_count")


def save_tables(tables: Mapping[str, MatchTable], path) -> None:
    """Write setting name -> table as one compressed ``.npz`` (written atomically)."""
    import os
    import tempfile
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for name, t in tables.items():
        for f in _FIELDS:
            v = getattr(t, f)
            arrays[f"{name}/{f}"] = v.astype(np.str_) if f == "tokens" else v
        arrays[f"{name}/thresholds"] = np.asarray(t.thresholds)
        arrays[f"{name}/clip"] = np.asarray([t.min_recall, t.min_precision])
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_tables(path) -> dict[str, MatchTable]:
    """The tables ``save_tables`` wrote."""
    with np.load(path, allow_pickle=False) as z:
        names = sorted({k.rsplit("/", 1)[0] for k in z.files})
        out = {}
        for name in names:
            clip = z[f"{name}/clip"]
            out[name] = MatchTable(
                *(z[f"{name}/{f}"] for f in _FIELDS),
                thresholds=tuple(float(x) for x in z[f"{name}/thresholds"]),
                min_recall=float(clip[0]),
                min_precision=float(clip[1]),
            )
    return out
