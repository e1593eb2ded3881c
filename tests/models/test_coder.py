"""The shared box coder: hand-computed codes, the grid's cell convention, exact round trips."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.geometry.boxes import wrap_angle
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.coder import CODE_SIZE, BoxCoder

GRID = BEVGrid((-2.0, 2.0, 0.5), (-3.0, 3.0, 0.25))


def test_hand_computed_code():
    # x = 1.3: continuous col (1.3 + 2) / 0.5 = 6.6, cell 6 centred at 6.5 -> dx = 0.1.
    # y = -0.4: continuous row (-0.4 + 3) / 0.25 = 10.4, cell 10 centred at 10.5 -> dy = -0.1.
    box = torch.tensor([[1.3, -0.4, 0.7, 4.0, 2.0, 1.5, math.pi / 6, 3.0, -1.0]], dtype=torch.float64)
    coder = BoxCoder(GRID)
    cell = coder.containing_cell(box[:, :2])
    assert cell.tolist() == [[6, 10]]
    code = coder.encode(box, cell)
    expected = [0.1, -0.1, 0.7, math.log(4), math.log(2), math.log(1.5), 0.5, math.sqrt(3) / 2, 3.0, -1.0]
    np.testing.assert_allclose(code[0].numpy(), expected, atol=1e-12)


def test_zero_offset_decodes_to_the_grid_cell_centre():
    coder = BoxCoder(GRID)
    rows, cols = torch.meshgrid(torch.arange(GRID.H), torch.arange(GRID.W), indexing="ij")
    cells = torch.stack([cols, rows], -1)
    codes = torch.zeros(GRID.H, GRID.W, CODE_SIZE)
    codes[..., 7] = 1.0  # cos yaw
    boxes = coder.decode(codes, cells)
    torch.testing.assert_close(boxes[..., :2], GRID.cell_centres())


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-60, 60),
    y=st.floats(-60, 60),
    z=st.floats(-5, 5),
    dims=st.tuples(st.floats(0.05, 30), st.floats(0.05, 30), st.floats(0.05, 10)),
    yaw=st.floats(-10, 10),
    vel=st.tuples(st.floats(-40, 40), st.floats(-40, 40)),
    cell=st.tuples(st.integers(-5, 200), st.integers(-5, 200)),
)
def test_round_trip(x, y, z, dims, yaw, vel, cell):
    coder = BoxCoder(BEVGrid((-54.0, 54.0, 0.6), (-54.0, 54.0, 0.6)))
    box = torch.tensor([[x, y, z, *dims, yaw, *vel]], dtype=torch.float64)
    back = coder.decode(coder.encode(box, torch.tensor([cell])), torch.tensor([cell]))
    np.testing.assert_allclose(
        back[0, [0, 1, 2, 3, 4, 5, 7, 8]].numpy(),
        box[0, [0, 1, 2, 3, 4, 5, 7, 8]].numpy(),
        rtol=1e-9,
        atol=1e-9,
    )
    assert abs(float(wrap_angle(back[0, 6].item() - yaw))) < 1e-9


def test_round_trip_float32_and_nan_velocity():
    coder = BoxCoder(GRID)
    box = torch.tensor([[1.3, -0.4, 0.7, 4.0, 2.0, 1.5, 2.5, float("nan"), float("nan")]])
    cell = coder.containing_cell(box[:, :2])
    code = coder.encode(box, cell)
    assert torch.isnan(code[0, 8:]).all() and torch.isfinite(code[0, :8]).all()
    back = coder.decode(code, cell)
    torch.testing.assert_close(back[0, :7], box[0, :7], atol=1e-5, rtol=1e-5)
