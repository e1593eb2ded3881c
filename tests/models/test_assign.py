"""Hungarian assignment against brute force, and the TransFusion cost against its terms
computed directly (the IoU term with shapely)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.geometry.boxes import bev_corners
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.assign import (
    assign,
    bev_centre_l1_cost,
    focal_class_cost,
    hungarian,
    transfusion_cost,
)

GRID = BEVGrid((-20.0, 20.0, 0.5), (-10.0, 10.0, 0.5))


def brute_force_min(cost: np.ndarray) -> float:
    """Minimum total cost over all one-to-one matchings of size min(N, M)."""
    N, M = cost.shape
    if N >= M:
        return min(sum(cost[p[j], j] for j in range(M)) for p in itertools.permutations(range(N), M))
    return min(sum(cost[i, p[i]] for i in range(N)) for p in itertools.permutations(range(M), N))


@settings(max_examples=60, deadline=None)
@given(
    N=st.integers(1, 5),
    M=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
    integer=st.booleans(),
)
def test_hungarian_equals_brute_force(N, M, seed, integer):
    rng = np.random.default_rng(seed)
    # Integer costs create ties; the optimum value must still agree.
    cost = rng.integers(0, 4, (N, M)).astype(float) if integer else rng.normal(size=(N, M))
    rows, cols = hungarian(torch.from_numpy(cost))
    K = min(N, M)
    assert len(rows) == len(cols) == K
    assert len(set(rows.tolist())) == K and len(set(cols.tolist())) == K
    assert cost[rows.numpy(), cols.numpy()].sum() == pytest.approx(brute_force_min(cost))


def test_hungarian_tolerates_non_finite_costs_and_empty_matrices():
    cost = torch.tensor([[float("nan"), 1.0], [2.0, float("inf")]])
    rows, cols = hungarian(cost)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 1), (1, 0)]
    rows, cols = hungarian(torch.zeros(3, 0))
    assert rows.numel() == cols.numel() == 0


def test_focal_class_cost_formula():
    logits = torch.tensor([[1.0, -2.0, 0.3], [-0.5, 2.5, 0.0]])
    labels = torch.tensor([2, 0, 1])
    got = focal_class_cost(logits, labels)
    for i in range(2):
        for j, c in enumerate(labels.tolist()):
            p = 1 / (1 + math.exp(-logits[i, c].item()))
            pos = -math.log(p) * 0.25 * (1 - p) ** 2
            neg = -math.log(1 - p) * 0.75 * p**2
            assert got[i, j].item() == pytest.approx(pos - neg, rel=1e-5)


def test_bev_l1_cost_is_normalised_by_the_grid_extent():
    pred = torch.tensor([[0.0, 0.0], [10.0, -5.0]])
    gt = torch.tensor([[4.0, 2.0]])
    got = bev_centre_l1_cost(pred, gt, GRID)
    # Extents 40 m in x and 20 m in y.
    assert got[:, 0].tolist() == pytest.approx([4 / 40 + 2 / 20, 6 / 40 + 7 / 20])


def shapely_iou_3d(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = shapely.Polygon(bev_corners(a[None])[0]), shapely.Polygon(bev_corners(b[None])[0])
    dz = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    inter = pa.intersection(pb).area * dz
    return inter / (a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter)


def test_cost_terms_and_weights():
    logits = torch.tensor([[0.5, -1.0], [-2.0, 1.0], [0.0, 0.0]])
    preds = torch.tensor(
        [
            [1.0, 1.0, 0.0, 4.0, 2.0, 1.5, 0.3, 0.0, 0.0],
            [-5.0, 3.0, 0.2, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            [8.0, -6.0, 0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 0.0],
        ]
    )
    gts = torch.tensor(
        [[1.5, 0.8, 0.1, 4.2, 1.9, 1.6, 0.1, 1.0, 0.0], [-5.2, 3.1, 0.0, 0.9, 1.1, 1.2, 0.5, 0.0, 0.0]]
    )
    labels = torch.tensor([0, 1])
    no_iou = transfusion_cost(logits, preds, gts, labels, GRID, iou_weight=0.0)
    want = 0.15 * focal_class_cost(logits, labels) + 0.25 * bev_centre_l1_cost(preds[:, :2], gts[:, :2], GRID)
    torch.testing.assert_close(no_iou, want)
    with_iou = transfusion_cost(logits, preds, gts, labels, GRID)
    ious = np.array([[shapely_iou_3d(p, g) for g in gts.double().numpy()] for p in preds.double().numpy()])
    assert ious[0, 0] > 0.5 and ious[1, 1] > 0.3 and ious[2].max() == 0
    np.testing.assert_allclose((no_iou - with_iou).numpy() / 0.25, ious, atol=1e-5)


@pytest.mark.parametrize("iou_weight", [0.0, 0.25])
def test_assign_matches_nearby_queries(iou_weight):
    # Four queries, two GT: query 3 sits on GT 0, query 1 on GT 1; queries 0 and 2 are far.
    preds = torch.zeros(4, 9)
    preds[:, 3:6] = torch.tensor([4.0, 2.0, 1.5])
    preds[:, :2] = torch.tensor([[15.0, 8.0], [-3.0, 2.0], [-15.0, -8.0], [6.0, -4.0]])
    gts = preds[[3, 1]].clone()
    gts[:, :2] += 0.2
    logits = torch.zeros(4, 10)
    match = assign(logits, preds, gts, torch.tensor([0, 0]), GRID, iou_weight=iou_weight)
    assert sorted(zip(match.gt_idx.tolist(), match.pred_idx.tolist())) == [(0, 3), (1, 1)]
    empty = assign(logits, preds, gts[:0], torch.zeros(0, dtype=torch.long), GRID)
    assert empty.pred_idx.numel() == 0
