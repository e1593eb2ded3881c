"""The project's property tests in one place, as compact versions (fewer examples) of the full ones:

| property | full version |
|---|---|
| rotated BEV IoU: symmetric, in [0, 1], 1 for identical boxes, equal to shapely | tests/geometry/test_iou.py |
| metric: independent of sample order; AP 1 for exact predictions, 0 for none | tests/evaluation/test_metrics.py |
| box coder: encode then decode is the identity | tests/models/test_coder.py |
| a corruption at zero severity is the identity | tests/data/test_misalign.py |

Each compares against an independent reference (shapely polygons, exact inputs, hand-built
predictions); the full versions add devkit parity, brute-force AP and many edge cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from factories import make_sample
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.affinity import rotate, translate
from shapely.geometry import box as shapely_box

from contrastalign.classes import CLASSES
from contrastalign.data.misalign import Corrupt, parse_noise, perturb_cam2lidar
from contrastalign.evaluation.metrics import SampleGroundTruth, SamplePredictions, evaluate
from contrastalign.geometry.boxes import wrap_angle
from contrastalign.geometry.grid import BEVGrid
from contrastalign.geometry.iou import rotated_iou_bev
from contrastalign.models.heads.coder import BoxCoder

COMPACT = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- rotated IoU
@st.composite
def boxes(draw, max_n=5):
    n = draw(st.integers(0, max_n))
    rows = [
        [
            draw(st.floats(-4, 4)),
            draw(st.floats(-4, 4)),
            0.0,
            draw(st.floats(0.1, 6)),
            draw(st.floats(0.1, 6)),
            1.0,
            draw(st.floats(-7, 7)),
        ]
        for _ in range(n)
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def _polygon(b):
    return translate(
        rotate(shapely_box(-b[3] / 2, -b[4] / 2, b[3] / 2, b[4] / 2), b[6], use_radians=True, origin=(0, 0)),
        b[0],
        b[1],
    )


@COMPACT
@given(A=boxes(), B=boxes())
def test_rotated_iou_symmetric_bounded_identity_and_equal_to_shapely(A, B):
    a, b = torch.tensor(A), torch.tensor(B)
    ab = rotated_iou_bev(a, b)
    torch.testing.assert_close(ab, rotated_iou_bev(b, a).T, rtol=0, atol=1e-12)
    assert torch.all((ab >= 0) & (ab <= 1 + 1e-12))
    if len(A):
        torch.testing.assert_close(torch.diagonal(rotated_iou_bev(a, a)), torch.ones(len(A), dtype=a.dtype))
    for i, p in enumerate(map(_polygon, A)):
        for j, q in enumerate(map(_polygon, B)):
            inter = p.intersection(q).area
            assert float(ab[i, j]) == pytest.approx(inter / (p.area + q.area - inter), abs=1e-6)


# ----------------------------------------------------------------------------- the metric
@st.composite
def scenes(draw):
    """Up to 4 samples of up to 5 GT boxes of any class, all with points and within 30 m of the ego
    (the shortest class range, so every box is evaluated)."""
    gt = {}
    for s in range(draw(st.integers(1, 4))):
        n = draw(st.integers(0, 5))
        b = np.zeros((n, 9))
        for i in range(n):
            b[i, :2] = [draw(st.floats(-20, 20)), draw(st.floats(-20, 20))]
            b[i, 3:6] = [draw(st.floats(0.5, 6)), draw(st.floats(0.5, 3)), draw(st.floats(0.5, 3))]
            b[i, 6] = draw(st.floats(-math.pi, math.pi))
        labels = np.array([draw(st.integers(0, len(CLASSES) - 1)) for _ in range(n)], dtype=np.int64)
        gt[f"s{s}"] = SampleGroundTruth(b, labels, np.full(n, -1), np.full(n, 5), np.zeros(2))
    return gt


def _exact(gt: dict) -> dict:
    """Predictions equal to the GT, with distinct scores (no ties: order-free by construction)."""
    out, k = {}, 0
    for tok, g in gt.items():
        n = len(g.boxes)
        out[tok] = SamplePredictions(g.boxes.copy(), 1.0 - (k + np.arange(n)) / 100.0, g.labels.copy())
        k += n
    return out


@COMPACT
@given(gt=scenes(), order=st.randoms(use_true_random=False))
def test_metric_is_order_free_one_for_exact_and_zero_for_none(gt, order):
    preds = _exact(gt)
    r = evaluate(gt, preds)
    present = {CLASSES[int(lab)] for g in gt.values() for lab in g.labels}
    for c in CLASSES:
        want = 1.0 if c in present else 0.0
        assert all(v == pytest.approx(want) for v in r.ap[c].values()), (c, r.ap[c])
    assert r.mean_ap == pytest.approx(len(present) / len(CLASSES))
    keys = list(gt)
    order.shuffle(keys)
    shuffled = evaluate({k: gt[k] for k in keys}, {k: preds[k] for k in reversed(keys)})
    assert shuffled.mean_ap == r.mean_ap and shuffled.nds == r.nds
    none = evaluate(gt, {k: SamplePredictions.empty() for k in gt})
    assert none.mean_ap == 0.0 and all(v == 0.0 for c in CLASSES for v in none.ap[c].values())


# ----------------------------------------------------------------------------- box coder
CODER = BoxCoder(BEVGrid((-54.0, 54.0, 0.6), (-54.0, 54.0, 0.6)))


@COMPACT
@given(
    xy=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
    z=st.floats(-5, 5),
    dims=st.tuples(st.floats(0.05, 30), st.floats(0.05, 30), st.floats(0.05, 10)),
    yaw=st.floats(-10, 10),
    vel=st.tuples(st.floats(-40, 40), st.floats(-40, 40)),
    cell=st.tuples(st.integers(-5, 185), st.integers(-5, 185)),
)
def test_box_coder_round_trips(xy, z, dims, yaw, vel, cell):
    box = torch.tensor([[*xy, z, *dims, yaw, *vel]], dtype=torch.float64)
    cells = torch.tensor([cell])
    back = CODER.decode(CODER.encode(box, cells), cells)[0]
    keep = [0, 1, 2, 3, 4, 5, 7, 8]
    np.testing.assert_allclose(back[keep].numpy(), box[0, keep].numpy(), rtol=1e-9, atol=1e-9)
    assert abs(float(wrap_angle(back[6].item() - yaw))) < 1e-9


# ----------------------------------------------------------------------------- corruptions
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), token=st.text(min_size=1, max_size=8))
def test_spatial_corruption_at_zero_severity_is_the_identity(seed, token):
    s = make_sample()
    for spec in ("clean", "spatial:rot_deg=0,trans_m=0", "spatial:rot_deg=0,trans_m=0:rigid"):
        np.testing.assert_array_equal(
            perturb_cam2lidar(s.cam2lidar, parse_noise(spec, seed=seed), token), s.cam2lidar
        )


_FIELDS = (
    "points",
    "images",
    "intrinsics",
    "cam2lidar",
    "boxes",
    "labels",
    "post_rot",
    "lidar_aug",
    "image_valid",
)


def test_temporal_corruption_at_zero_lag_is_the_identity(nusc_mini2):
    """On real nuScenes: a zero lag picks each sensor's own keyframe."""
    from contrastalign.data.nuscenes import NuScenesSource

    src = NuScenesSource(nusc_mini2, "v1.0-mini")
    for modality in ("camera", "lidar"):
        got = Corrupt(parse_noise(f"temporal:lag=0:{modality}"))(src, 0)
        ref = src[0]
        for name in _FIELDS:
            np.testing.assert_array_equal(
                getattr(got, name), getattr(ref, name), err_msg=f"{modality}: {name}"
            )
