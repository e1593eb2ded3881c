"""Gaussian heatmap targets: the radius rule against a numeric solution of the overlap
conditions (IoU from shapely), the kernel against its formula, and peak placement."""

from __future__ import annotations

import math

import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.targets import draw_gaussian, gaussian_radius, heatmap_targets


def iou(a, b) -> float:
    pa, pb = shapely.box(*a), shapely.box(*b)
    return pa.intersection(pb).area / pa.union(pb).area


def perturbed(case: int, l: float, w: float, r: float):
    """The GT box [0, l] x [0, w] and its corner-perturbed copy for CornerNet's three cases."""
    gt = (0.0, 0.0, l, w)
    if case == 1:  # both corners shifted by r the same way
        return gt, (r, r, l + r, w + r)
    if case == 2:  # both corners moved inwards by r
        return gt, (r, r, l - r, w - r)
    return gt, (-r, -r, l + r, w + r)  # both corners moved outwards by r


def numeric_root(case: int, l: float, w: float, overlap: float) -> float:
    """The r at which the perturbed box's IoU falls to ``overlap`` (IoU decreases in r), by bisection."""
    lo = 0.0
    hi = {1: min(l, w), 2: min(l, w) / 2, 3: 10 * (l + w) / overlap}[case]
    for _ in range(80):
        mid = (lo + hi) / 2
        if iou(*perturbed(case, l, w, mid)) >= overlap:
            lo = mid
        else:
            hi = mid
    return lo


@settings(max_examples=40, deadline=None)
@given(l=st.floats(0.5, 40), w=st.floats(0.5, 40), overlap=st.floats(0.05, 0.9))
def test_radius_rules_against_the_overlap_conditions(l, w, overlap):
    r1, r2, r3 = (numeric_root(c, l, w, overlap) for c in (1, 2, 3))
    exact = gaussian_radius(torch.tensor(l), torch.tensor(w), overlap, rule="exact").item()
    assert exact == pytest.approx(min(r1, r2, r3), rel=1e-6, abs=1e-9)
    # The anchors' formula, in terms of the same roots (see the targets module docstring).
    anchor = gaussian_radius(torch.tensor(l), torch.tensor(w), overlap, rule="centerpoint").item()
    assert anchor == pytest.approx(
        min((l + w) - r1, 2 * (l + w) - 4 * r2, 4 * overlap * r3), rel=1e-6, abs=1e-9
    )


def test_radius_hand_values():
    # 10 x 10 cells at overlap 0.1. Anchor: case 3 as coded,
    # (-0.2 * 20 + sqrt((0.2 * 20)^2 + 16 * 0.1 * 0.9 * 100)) / 2 = (-4 + sqrt(160)) / 2.
    assert gaussian_radius(torch.tensor(10.0), torch.tensor(10.0)).item() == pytest.approx(
        (-4 + math.sqrt(160)) / 2
    )
    # Exact: case 2, (h - 2r)^2 = 0.1 h^2 -> r = h (1 - sqrt(0.1)) / 2.
    exact = gaussian_radius(torch.tensor(10.0), torch.tensor(10.0), rule="exact").item()
    assert exact == pytest.approx(10 * (1 - math.sqrt(0.1)) / 2)
    with pytest.raises(ValueError, match="rule must be one of"):
        gaussian_radius(torch.tensor(1.0), torch.tensor(1.0), rule="cornernet")


@pytest.mark.parametrize("radius", [0, 1, 2, 5])
def test_draw_gaussian_values(radius):
    hm = torch.zeros(15, 17)
    draw_gaussian(hm, col=8, row=6, radius=radius)
    sigma = (2 * radius + 1) / 6
    for i in range(15):
        for j in range(17):
            di, dj = i - 6, j - 8
            want = (
                math.exp(-(di * di + dj * dj) / (2 * sigma * sigma))
                if max(abs(di), abs(dj)) <= radius
                else 0.0
            )
            if want < 2.2e-16:
                want = 0.0
            assert hm[i, j].item() == pytest.approx(want, abs=1e-7)
    assert hm[6, 8].item() == 1.0 and hm.argmax().item() == 6 * 17 + 8


def test_draw_gaussian_clips_at_borders_and_merges_by_max():
    a, b, both = torch.zeros(6, 7), torch.zeros(6, 7), torch.zeros(6, 7)
    draw_gaussian(a, col=0, row=5, radius=3)
    draw_gaussian(b, col=2, row=4, radius=2)
    draw_gaussian(both, col=0, row=5, radius=3)
    draw_gaussian(both, col=2, row=4, radius=2)
    assert torch.equal(both, torch.maximum(a, b))
    # The clipped corner copy equals the unclipped kernel's matching part.
    big = torch.zeros(20, 20)
    draw_gaussian(big, col=10, row=10, radius=3)
    assert torch.equal(a[2:6, 0:4], big[7:11, 10:14])
    # A centre beyond the map still draws its tail inside it.
    c = torch.zeros(6, 7)
    draw_gaussian(c, col=-1, row=2, radius=2)
    ref = draw_gaussian(torch.zeros(20, 20), col=10, row=10, radius=2)
    assert torch.equal(c[0:5, 0:2], ref[8:13, 11:13]) and c[:, 2:].sum() == 0 and c[5:].sum() == 0


def test_heatmap_targets_peaks_and_radius():
    grid = BEVGrid((-10.0, 10.0, 0.5), (-6.0, 6.0, 0.5))  # 24 x 40
    boxes = torch.tensor(
        [
            [1.3, -2.2, 0.0, 4.5, 2.0, 1.6, 0.3, 1.0, 0.0],  # car: col 22, row 7
            [-9.9, 5.9, 0.0, 0.6, 0.6, 1.7, 0.0, float("nan"), float("nan")],  # pedestrian: col 0, row 23
            [12.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0],  # outside the grid: ignored
        ]
    )
    labels = torch.tensor([0, 5, 1])
    t = heatmap_targets(boxes, labels, grid, num_classes=10)
    assert t.heatmap.shape == (10, 24, 40)
    assert t.keep.tolist() == [0, 1] and t.cells.tolist() == [[22, 7], [0, 23]]
    peaks = (t.heatmap == 1).nonzero().tolist()
    assert peaks == [[0, 7, 22], [5, 23, 0]]
    assert t.heatmap[1].max() == 0  # the outside box drew nothing
    # Radius: anchor rule on (9 x 4) cells, floored, at least 2; the pedestrian's is the minimum 2.
    r_car = max(2, int(gaussian_radius(torch.tensor(9.0), torch.tensor(4.0)).item()))
    assert t.radius.tolist() == [r_car, 2]
    rows_lit = (t.heatmap[0].sum(1) > 0).nonzero().squeeze(1)
    assert rows_lit.min().item() == 7 - r_car and rows_lit.max().item() == 7 + r_car


def test_heatmap_targets_reject_bad_labels():
    grid = BEVGrid((-4.0, 4.0, 1.0), (-4.0, 4.0, 1.0))
    with pytest.raises(ValueError, match=r"gt_labels must lie in \[0, 10\)"):
        heatmap_targets(torch.zeros(1, 9) + 1, torch.tensor([10]), grid, 10)
