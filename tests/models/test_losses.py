"""Losses against their formulas, written element by element with ``math``."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.models.losses import gaussian_focal_loss, sigmoid_focal_loss, weighted_l1_loss


def sig(x: float) -> float:
    return 1 / (1 + math.exp(-x))


def test_gaussian_focal_loss_formula():
    logits = torch.tensor([[2.0, -1.0, 0.5], [-3.0, 0.0, 1.5]])
    target = torch.tensor([[1.0, 0.3, 0.0], [0.9, 1.0, 0.5]])
    want = 0.0
    for x, t in zip(logits.flatten().tolist(), target.flatten().tolist()):
        p = sig(x)
        want += -math.log(p) * (1 - p) ** 2 if t == 1 else -math.log(1 - p) * p**2 * (1 - t) ** 4
    assert gaussian_focal_loss(logits, target).item() == pytest.approx(want, rel=1e-6)


def test_sigmoid_focal_loss_formula():
    logits = torch.tensor([[2.0, -1.0, 0.5], [-3.0, 0.0, 1.5]])
    target = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    want = 0.0
    for x, t in zip(logits.flatten().tolist(), target.flatten().tolist()):
        p = sig(x)
        want += -0.25 * (1 - p) ** 2 * math.log(p) if t == 1 else -0.75 * p**2 * math.log(1 - p)
    assert sigmoid_focal_loss(logits, target).item() == pytest.approx(want, rel=1e-6)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-30, 30), min_size=1, max_size=12), st.floats(0.05, 0.95), st.floats(0, 5))
def test_focal_losses_finite_and_match_formula(xs, alpha, gamma):
    logits = torch.tensor(xs, dtype=torch.float64)
    target = (torch.arange(len(xs)) % 2).double()
    got = sigmoid_focal_loss(logits, target, alpha, gamma).item()
    want = 0.0
    for x, t in zip(xs, target.tolist()):
        # log-sigmoid written stably for the reference too: log p = -log(1 + e^-x).
        log_p = -math.log1p(math.exp(-x)) if x > 0 else x - math.log1p(math.exp(x))
        log_q = log_p - x  # log(1 - p)
        p = math.exp(log_p)
        want += -alpha * (1 - p) ** gamma * log_p if t == 1 else -(1 - alpha) * p**gamma * log_q
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    g = gaussian_focal_loss(logits, torch.where(target == 1, 1.0, 0.4).double())
    assert math.isfinite(g.item())


def test_weighted_l1_with_code_weights_row_weights_and_nan_targets():
    pred = torch.tensor([[1.0, 2.0, 3.0], [0.5, -1.0, 4.0]], requires_grad=True)
    target = torch.tensor([[0.0, 2.5, float("nan")], [1.0, 1.0, 1.0]])
    cw = [1.0, 2.0, 0.2]
    got = weighted_l1_loss(pred, target, cw, weights=torch.tensor([1.0, 0.5]))
    want = (1.0 * 1 + 2.0 * 0.5) + 0.5 * (1.0 * 0.5 + 2.0 * 2.0 + 0.2 * 3.0)
    assert got.item() == pytest.approx(want)
    got.backward()
    assert torch.isfinite(pred.grad).all()
    assert pred.grad[0, 2] == 0  # the NaN target gives no gradient
    torch.testing.assert_close(pred.grad, torch.tensor([[1.0, -2.0, 0.0], [-0.5, -1.0, 0.1]]))


def test_shape_errors_name_the_inputs():
    with pytest.raises(ValueError, match="code_weights has 2 entries"):
        weighted_l1_loss(torch.zeros(3, 4), torch.zeros(3, 4), [1.0, 1.0])
    with pytest.raises(ValueError, match="heatmap logits"):
        gaussian_focal_loss(torch.zeros(2, 3), torch.zeros(3, 2))
