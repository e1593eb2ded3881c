"""Paired bootstrap of the mAP: the re-weighted curves against the metric itself.

References: ``metrics.evaluate`` on the full set (weights of one), on subsets (0/1 weights), and
on explicitly duplicated samples (integer weights: the documented small difference).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.evaluation.bootstrap import (
    bootstrap_map,
    bootstrap_weights,
    interval,
    load_tables,
    match_table,
    save_tables,
)
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions, evaluate


def _scene(seed: int, n_samples: int = 12, n_classes: int = 3, quantise: bool = False):
    """GT boxes of a few classes and noisy detections of them plus false positives; scores
    quantised on request so that ties across samples happen."""
    rng = np.random.default_rng(seed)
    gts, preds = {}, {}
    for s in range(n_samples):
        m = int(rng.integers(0, 8))
        g = np.zeros((m, 9))
        g[:, :2] = rng.uniform(-40, 40, size=(m, 2))
        g[:, 3:6] = rng.uniform(0.5, 5, size=(m, 3))
        labels = rng.integers(0, n_classes, m)
        keep = rng.uniform(size=m) < 0.8
        p = g[keep].copy()
        p[:, :2] += rng.normal(0, 1.0, size=(len(p), 2))
        k = int(rng.integers(0, 5))
        fp = np.zeros((k, 9))
        fp[:, :2] = rng.uniform(-40, 40, size=(k, 2))
        fp[:, 3:6] = 2.0
        boxes = np.concatenate([p, fp])
        scores = rng.uniform(0.05, 1.0, len(boxes))
        if quantise:
            scores = np.round(scores, 1)
        plabels = np.concatenate([labels[keep], rng.integers(0, n_classes, k)])
        token = f"tok{(s * 7919) % 1000:03d}-{s}"
        gts[token] = SampleGroundTruth(g, labels, np.full(m, -1), np.full(m, 5), np.zeros(2))
        preds[token] = SamplePredictions(boxes, scores, plabels)
    return gts, preds


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), quantise=st.booleans())
def test_unit_weights_reproduce_the_metric(seed, quantise):
    gts, preds = _scene(seed, quantise=quantise)
    t = match_table(gts, preds)
    got = bootstrap_map(t, np.ones((1, len(t.tokens))))[0]
    assert got == pytest.approx(evaluate(gts, preds).mean_ap, abs=1e-12)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), data=st.data())
def test_zero_one_weights_are_the_metric_on_the_subset(seed, data):
    gts, preds = _scene(seed)
    t = match_table(gts, preds)
    chosen = data.draw(st.lists(st.booleans(), min_size=len(t.tokens), max_size=len(t.tokens)))
    if not any(chosen):
        chosen[0] = True
    sub = [tok for tok, c in zip(t.tokens.tolist(), chosen) if c]
    want = evaluate({k: gts[k] for k in sub}, {k: preds[k] for k in sub}).mean_ap
    got = bootstrap_map(t, np.asarray(chosen, dtype=float)[None])[0]
    assert got == pytest.approx(want, abs=1e-12)


def test_integer_weights_are_the_metric_on_duplicated_samples():
    """A sample drawn k times: the metric on k renamed copies of it."""
    worst = 0.0
    for seed in range(6):
        gts, preds = _scene(seed, n_samples=20)
        t = match_table(gts, preds)
        w = bootstrap_weights(len(t.tokens), 3, seed=seed)
        got = bootstrap_map(t, w)
        for r in range(len(w)):
            g2, p2 = {}, {}
            for tok, k in zip(t.tokens.tolist(), w[r]):
                for c in range(int(k)):
                    g2[f"{tok}#{c}"], p2[f"{tok}#{c}"] = gts[tok], preds[tok]
            worst = max(worst, abs(got[r] - evaluate(g2, p2).mean_ap))
    assert worst < 1e-12


def test_pairing_aligns_tokens_and_refuses_other_samples():
    gts, preds = _scene(3)
    t = match_table(gts, preds)
    order = list(reversed(t.tokens.tolist()))
    a = t.aligned(order)
    w = bootstrap_weights(len(order), 5, seed=1)
    # The same draws by token give the same replicates whatever the table's own order.
    perm = [t.tokens.tolist().index(tok) for tok in order]
    w_orig = np.zeros_like(w)
    w_orig[:, perm] = w
    np.testing.assert_allclose(bootstrap_map(a, w), bootstrap_map(t, w_orig), atol=1e-12)
    with pytest.raises(ValueError, match="different samples"):
        t.aligned(order[:-1] + ["other"])


def test_interval_and_files(tmp_path):
    lo, hi = interval(np.arange(1001) / 1000.0)
    assert lo == pytest.approx(0.025) and hi == pytest.approx(0.975)
    assert all(np.isnan(interval(np.array([np.nan]))))
    gts, preds = _scene(5)
    t = match_table(gts, preds)
    save_tables({"clean": t, "spatial/graphbev_code": t}, tmp_path / "tables.npz")
    back = load_tables(tmp_path / "tables.npz")
    assert set(back) == {"clean", "spatial/graphbev_code"}
    w = np.ones((1, len(t.tokens)))
    assert bootstrap_map(back["clean"], w)[0] == pytest.approx(evaluate(gts, preds).mean_ap, abs=1e-12)
