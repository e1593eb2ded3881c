"""Rotated IoU against shapely polygons and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely.affinity
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import box as shapely_box

from contrastalign.geometry import iou as iou_module
from contrastalign.geometry.iou import (
    bev_intersection_area,
    rotated_iou_3d,
    rotated_iou_bev,
    rotated_iou_bev_pairwise,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TOL = {torch.float64: 1e-5, torch.float32: 1e-4}


def footprint(b) -> shapely.Polygon:
    """Shapely BEV footprint built by shapely's own affine maps (independent of the code)."""
    x, y, _, l, w, _, yaw = (float(v) for v in b[:7])
    rect = shapely_box(-l / 2, -w / 2, l / 2, w / 2)
    rect = shapely.affinity.rotate(rect, yaw, origin=(0, 0), use_radians=True)
    return shapely.affinity.translate(rect, x, y)


def shapely_iou(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    out = np.zeros((len(A), len(B)))
    pa, pb = [footprint(a) for a in A], [footprint(b) for b in B]
    for i, p in enumerate(pa):
        for j, q in enumerate(pb):
            inter = p.intersection(q).area
            out[i, j] = inter / (p.area + q.area - inter)
    return out


def z_overlap(a, b) -> float:
    """Length of [za - ha/2, za + ha/2] intersected with [zb - hb/2, zb + hb/2]."""
    lo = max(a[2] - a[5] / 2, b[2] - b[5] / 2)
    hi = min(a[2] + a[5] / 2, b[2] + b[5] / 2)
    return max(0.0, hi - lo)


def box(x=0.0, y=0.0, l=1.0, w=1.0, yaw=0.0, z=0.0, h=1.0) -> list[float]:
    return [x, y, z, l, w, h, yaw]


def t(rows, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(rows, dtype=dtype).reshape(-1, 7)


sizes = st.floats(0.05, 20.0)
yaws = st.floats(-20.0, 20.0)


@st.composite
def box_sets(draw, max_n: int = 6, spread: float = 6.0):
    """Random boxes clustered so that many pairs overlap, a few do not."""
    n = draw(st.integers(0, max_n))
    rows = []
    for _ in range(n):
        rows.append(
            box(
                draw(st.floats(-spread, spread)),
                draw(st.floats(-spread, spread)),
                draw(sizes),
                draw(sizes),
                draw(yaws),
                draw(st.floats(-2, 2)),
                draw(st.floats(0.05, 5)),
            )
        )
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


@st.composite
def overlapping_pair(draw):
    """Two boxes whose centres are within the larger one's half diagonal: mostly overlapping."""
    a = box(draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), draw(sizes), draw(sizes), draw(yaws))
    reach = 0.5 * math.hypot(a[3], a[4])
    b = box(
        a[0] + draw(st.floats(-reach, reach)),
        a[1] + draw(st.floats(-reach, reach)),
        draw(sizes),
        draw(sizes),
        draw(yaws),
    )
    return np.array([a]), np.array([b])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@SETTINGS
@given(A=box_sets(), B=box_sets())
def test_matches_shapely_all_pairs(dtype, A, B):
    # Round the inputs to the dtype first so that shapely sees exactly the boxes torch sees.
    a, b = torch.tensor(A, dtype=dtype), torch.tensor(B, dtype=dtype)
    ref = shapely_iou(a.double().numpy(), b.double().numpy())
    got = rotated_iou_bev(a, b)
    assert got.shape == (len(A), len(B)) and got.dtype == dtype
    np.testing.assert_allclose(got.double().numpy(), ref, atol=TOL[dtype], rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@SETTINGS
@given(pair=overlapping_pair())
def test_overlapping_pairs_far_from_origin_match_shapely(dtype, pair):
    a, b = (torch.tensor(v, dtype=dtype) for v in pair)
    ref = shapely_iou(a.double().numpy(), b.double().numpy())
    np.testing.assert_allclose(rotated_iou_bev(a, b).double().numpy(), ref, atol=TOL[dtype], rtol=0)


@SETTINGS
@given(A=box_sets(), B=box_sets())
def test_symmetric_and_bounded(A, B):
    a, b = torch.tensor(A), torch.tensor(B)
    ab, ba = rotated_iou_bev(a, b), rotated_iou_bev(b, a)
    torch.testing.assert_close(ab, ba.T, atol=1e-12, rtol=0)
    assert torch.all((ab >= 0) & (ab <= 1 + 1e-12))


@SETTINGS
@given(A=box_sets(max_n=5).filter(len))
def test_identical_boxes_have_iou_one(A):
    for dtype in (torch.float64, torch.float32):
        a = torch.tensor(A, dtype=dtype)
        torch.testing.assert_close(
            torch.diagonal(rotated_iou_bev(a, a)), torch.ones(len(A), dtype=dtype), atol=TOL[dtype], rtol=0
        )


@SETTINGS
@given(A=box_sets(max_n=4).filter(len), turns=st.integers(-5, 5), flip=st.booleans())
def test_yaw_is_periodic_and_footprint_symmetric(A, turns, flip):
    # yaw + 2 pi k is the same box; yaw + pi is the same footprint.
    B = A.copy()
    B[:, 6] += 2 * math.pi * turns + (math.pi if flip else 0.0)
    a, b = torch.tensor(A), torch.tensor(B)
    torch.testing.assert_close(torch.diagonal(rotated_iou_bev(a, b)), torch.ones(len(A), dtype=a.dtype))


@SETTINGS
@given(pair=overlapping_pair())
def test_pairwise_matches_shapely(pair):
    a, b = (torch.tensor(np.repeat(v, 3, axis=0)) for v in pair)
    b[1, 0] += 1000.0  # one far pair in the middle
    ref = np.diag(shapely_iou(a.numpy(), b.numpy()))
    got = rotated_iou_bev_pairwise(a, b)
    assert got.shape == (3,)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-5, rtol=0)
    assert got[1] == 0


@SETTINGS
@given(A=box_sets(), B=box_sets())
def test_3d_matches_shapely_area_times_z_overlap(A, B):
    ref = np.zeros((len(A), len(B)))
    for i, a in enumerate(A):
        for j, b in enumerate(B):
            inter = footprint(a).intersection(footprint(b)).area * z_overlap(a, b)
            ref[i, j] = inter / (a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter)
    got = rotated_iou_3d(torch.tensor(A), torch.tensor(B))
    assert got.shape == (len(A), len(B))
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-5, rtol=0)


@SETTINGS
@given(A=box_sets(), B=box_sets())
def test_intersection_area_matches_shapely(A, B):
    ref = np.array([[footprint(a).intersection(footprint(b)).area for b in B] for a in A]).reshape(
        len(A), len(B)
    )
    np.testing.assert_allclose(
        bev_intersection_area(torch.tensor(A), torch.tensor(B)).numpy(), ref, atol=1e-6
    )


# Hand-computed cases ---------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_hand_computed_cases(dtype):
    cases = [
        # Unit squares offset by 0.5 along x: intersection 0.5, union 1.5.
        (box(), box(x=0.5), 1 / 3),
        # A unit square and itself rotated 45 degrees: the intersection is a regular octagon with
        # apothem 1/2, area 8 (1/2)^2 tan(pi/8) = 2 (sqrt 2 - 1); IoU = 1/sqrt(2).
        (box(), box(yaw=math.pi / 4), 1 / math.sqrt(2)),
        # A 4 x 1 bar and the same bar turned 90 degrees: a unit cross-over, union 4 + 4 - 1.
        (box(l=4, w=1), box(l=4, w=1, yaw=math.pi / 2), 1 / 7),
        # Containment: 1 x 1 inside 2 x 2 (rotated by 30 degrees, still inside).
        (box(l=2, w=2), box(yaw=math.pi / 6), 1 / 4),
        # Rotation by 90 degrees swaps l and w: 2 x 1 vs 1 x 2 turned by 90 degrees is identical.
        (box(l=2, w=1), box(l=1, w=2, yaw=math.pi / 2), 1.0),
        # Shared edge, no area in common.
        (box(), box(x=1.0), 0.0),
        # Shared edge between rotated boxes: b is a's neighbour along a's heading.
        (box(yaw=0.5), box(x=math.cos(0.5), y=math.sin(0.5), yaw=0.5), 0.0),
        # Corner touching corner.
        (box(), box(x=1.0, y=1.0), 0.0),
        # Far apart.
        (box(), box(x=100.0, y=-40.0, l=3, w=2, yaw=1.0), 0.0),
        # Half-overlapping, shifted along the heading of rotated boxes: 1/3 again.
        (box(yaw=2.0, l=2, w=0.5), box(x=math.cos(2.0), y=math.sin(2.0), yaw=2.0, l=2, w=0.5), 1 / 3),
        # Very elongated: 20 x 0.05 crossing 20 x 0.05 at right angles: intersection 0.05^2.
        (box(l=20, w=0.05), box(l=20, w=0.05, yaw=math.pi / 2), 0.0025 / (2 - 0.0025)),
    ]
    a = t([c[0] for c in cases], dtype)
    b = t([c[1] for c in cases], dtype)
    expected = torch.tensor([c[2] for c in cases], dtype=dtype)
    torch.testing.assert_close(rotated_iou_bev_pairwise(a, b), expected, atol=TOL[dtype] / 10, rtol=0)
    torch.testing.assert_close(torch.diagonal(rotated_iou_bev(a, b)), expected, atol=TOL[dtype] / 10, rtol=0)


def test_3d_hand_computed():
    # Same footprint, vertical extents [-1, 1] and [0, 2]: intersection 1 * area, union 3 * area.
    a = t([box(l=2, w=3, z=0.0, h=2.0)])
    b = t([box(l=2, w=3, z=1.0, h=2.0)])
    torch.testing.assert_close(rotated_iou_3d(a, b), torch.tensor([[1 / 3]], dtype=torch.float64))
    # Stacked boxes touching at z = 1: no volume in common.
    c = t([box(l=2, w=3, z=1.5, h=1.0)])
    d = t([box(l=2, w=3, z=0.5, h=1.0)])
    assert rotated_iou_3d(c, d).item() == 0.0
    # Unit squares offset by 0.5 in x (BEV IoU 1/3) and heights 1 and 2 sharing the centre:
    # intersection 0.5 * 1, union 1 + 2 - 0.5.
    e = t([box(h=1.0)])
    f = t([box(x=0.5, h=2.0)])
    torch.testing.assert_close(rotated_iou_3d(e, f), torch.tensor([[0.5 / 2.5]], dtype=torch.float64))


def test_empty_inputs():
    five = t([box(x=float(i)) for i in range(5)])
    none = torch.zeros((0, 7), dtype=torch.float64)
    for fn in (rotated_iou_bev, rotated_iou_3d, bev_intersection_area):
        assert fn(none, five).shape == (0, 5)
        assert fn(five, none).shape == (5, 0)
        assert fn(none, none).shape == (0, 0)
    assert rotated_iou_bev_pairwise(none, none).shape == (0,)


def test_extra_columns_are_ignored():
    a = torch.tensor([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 5.0, -3.0]])
    b = torch.tensor([[0.5, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, -1.0, 2.0]])
    torch.testing.assert_close(rotated_iou_bev(a, b), torch.tensor([[1 / 3]]))


def test_empty_footprints_give_zero():
    a = t([box(l=0.0), box(w=0.0), box(l=-1.0)])
    b = t([box(), box(l=0.0)])
    iou = rotated_iou_bev(a, b)
    assert torch.all(iou == 0) and torch.all(torch.isfinite(iou))


def test_far_boxes_are_zero_at_scale():
    rng = np.random.default_rng(0)
    A = np.zeros((300, 7))
    A[:, 0] = np.arange(300) * 10.0  # a row of 1 m boxes 10 m apart
    A[:, 3:6] = 1.0
    A[:, 6] = rng.uniform(-np.pi, np.pi, 300)
    a = torch.tensor(A)
    iou = rotated_iou_bev(a, a)
    torch.testing.assert_close(iou, torch.eye(300, dtype=torch.float64))


def test_chunking_and_row_blocks_do_not_change_the_result(monkeypatch):
    rng = np.random.default_rng(1)
    A = np.zeros((40, 7))
    A[:, :2] = rng.uniform(-4, 4, (40, 2))
    A[:, 3:6] = rng.uniform(0.5, 4, (40, 3))
    A[:, 6] = rng.uniform(-4, 4, 40)
    a, b = torch.tensor(A[:25]), torch.tensor(A[25:])
    ref = shapely_iou(A[:25], A[25:])
    np.testing.assert_allclose(rotated_iou_bev(a, b).numpy(), ref, atol=1e-9)
    np.testing.assert_allclose(rotated_iou_bev(a, b, chunk_pairs=7).numpy(), ref, atol=1e-9)
    # Screen only a few rows at a time, as happens for very large N x M.
    monkeypatch.setattr(iou_module, "_PRECHECK_PAIRS", 30)
    np.testing.assert_allclose(rotated_iou_bev(a, b, chunk_pairs=5).numpy(), ref, atol=1e-9)
    np.testing.assert_allclose(
        rotated_iou_bev_pairwise(a[:15], b, chunk_pairs=4).numpy(), np.diag(ref), atol=1e-9
    )


def test_half_precision_is_computed_in_float32():
    a = t([box(), box(l=2, yaw=0.3)], torch.float16)
    b = t([box(x=0.5), box(yaw=math.pi / 4)], torch.float16)
    got = rotated_iou_bev(a, b)
    assert got.dtype == torch.float16
    torch.testing.assert_close(got.float(), rotated_iou_bev(a.float(), b.float()), atol=1e-3, rtol=0)


def test_bad_input_errors_name_the_argument():
    good = t([box()])
    with pytest.raises(ValueError, match=r"boxes_a must have shape \(K, >=7\)"):
        rotated_iou_bev(torch.zeros(3, 5), good)
    with pytest.raises(ValueError, match="boxes_b must have shape"):
        rotated_iou_bev(good, torch.zeros(7))
    with pytest.raises(TypeError, match="boxes_a must be a floating-point tensor"):
        rotated_iou_bev(torch.zeros(1, 7, dtype=torch.int64), good)
    with pytest.raises(TypeError, match="boxes_b must be a torch.Tensor"):
        rotated_iou_bev(good, np.zeros((1, 7)))
    with pytest.raises(TypeError, match="cast both to one dtype"):
        rotated_iou_bev(good, good.float())
    with pytest.raises(ValueError, match="as many rows"):
        rotated_iou_bev_pairwise(good, t([box(), box()]))
    with pytest.raises(ValueError, match="chunk_pairs"):
        rotated_iou_bev(good, good, chunk_pairs=0)


# Autograd ---------------------------------------------------------------------------------------


def test_inputs_untouched_and_gradient_matches_finite_differences():
    # A generic configuration (no vertex on an edge), where the IoU is smooth.
    a = t([box(x=0.1, y=-0.2, l=2.0, w=1.2, yaw=0.3, h=1.5)]).requires_grad_()
    b = t([box(x=0.6, y=0.3, l=1.5, w=1.0, yaw=-0.4, z=0.2, h=1.0), box(x=-0.7, l=1.1, w=0.9, yaw=1.1)])
    b.requires_grad_()
    a0, b0 = a.detach().clone(), b.detach().clone()
    assert torch.autograd.gradcheck(lambda p, q: rotated_iou_bev(p, q), (a, b))
    assert torch.autograd.gradcheck(lambda p, q: rotated_iou_3d(p, q), (a, b))
    assert torch.autograd.gradcheck(lambda p, q: rotated_iou_bev_pairwise(p, q), (a, b[:1]))
    assert torch.equal(a.detach(), a0) and torch.equal(b.detach(), b0)


def test_gradient_is_finite_in_degenerate_configurations():
    a = t([box(), box(), box(), box(l=0.0)]).requires_grad_()
    b = t([box(), box(x=1.0), box(x=50.0), box()]).requires_grad_()  # identical, shared edge, far, empty
    rotated_iou_bev_pairwise(a, b).sum().backward()
    assert torch.all(torch.isfinite(a.grad)) and torch.all(torch.isfinite(b.grad))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    rng = np.random.default_rng(2)
    A = np.concatenate(
        [rng.uniform(-5, 5, (64, 3)), rng.uniform(0.1, 6, (64, 3)), rng.uniform(-7, 7, (64, 1))], 1
    )
    for dtype in (torch.float32, torch.float64):
        a = torch.tensor(A, dtype=dtype)
        cpu = rotated_iou_bev(a[:30], a[30:])
        gpu = rotated_iou_bev(a[:30].cuda(), a[30:].cuda())
        assert gpu.device.type == "cuda"
        torch.testing.assert_close(gpu.cpu(), cpu, atol=TOL[dtype], rtol=0)
        torch.testing.assert_close(
            rotated_iou_3d(a.cuda(), a.cuda()).cpu(), rotated_iou_3d(a, a), atol=TOL[dtype], rtol=0
        )


def test_non_finite_boxes_give_nan_in_their_row_and_column_only():
    a = t([box(), box(x=float("nan")), box(yaw=float("inf"))])
    b = t([box(x=0.5), box(l=float("nan")), box(z=float("nan"))])
    bev = rotated_iou_bev(a, b)
    assert torch.isnan(bev[1:]).all() and torch.isnan(bev[:, 1]).all()
    assert bev[0, 0].item() == pytest.approx(1 / 3) and bev[0, 2].item() == 1.0
    assert torch.isnan(bev_intersection_area(a, b)[1]).all()
    iou3 = rotated_iou_3d(a, b)
    assert torch.isnan(iou3[:, 2]).all() and iou3[0, 0].item() == pytest.approx(1 / 3)
    pair = rotated_iou_bev_pairwise(a, b)
    assert pair[0].item() == pytest.approx(1 / 3) and torch.isnan(pair[1:]).all()
