"""BEV grid conventions: cell centres, cell coordinates and grid_sample coordinates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.geometry.grid import BEVGrid

# Deliberately non-square, off-centre, with different steps in x and y.
GRID = BEVGrid.from_bounds([-10.0, 30.0, 0.5], [-20.0, 4.0, 0.75], [-5.0, 3.0, 0.2])


def index_map(grid: BEVGrid) -> torch.Tensor:
    """(1, 1, H, W) float64 tensor whose cell (i, j) holds i * W + j."""
    return torch.arange(grid.H * grid.W, dtype=torch.float64).reshape(1, 1, grid.H, grid.W)


def sample(grid: BEVGrid, xy: torch.Tensor, mode: str) -> torch.Tensor:
    norm = grid.metric_to_normalized(xy).reshape(1, 1, -1, 2)
    return F.grid_sample(index_map(grid), norm, mode=mode, align_corners=False).reshape(-1)


def test_sizes_of_the_bevfusion_grid():
    g = BEVGrid.from_bounds([-54.0, 54.0, 0.3], [-54.0, 54.0, 0.3], [-10.0, 10.0, 20.0])
    assert (g.H, g.W, g.Z) == (360, 360, 1)
    d = g.downsample(2)
    assert (d.H, d.W, d.dx, d.dy) == (180, 180, 0.6, 0.6)
    assert (GRID.H, GRID.W, GRID.Z) == (32, 80, 40)


def test_cell_centres_follow_the_convention():
    centres = GRID.cell_centres()
    assert centres.shape == (GRID.H, GRID.W, 2)
    for i in (0, 1, 17, GRID.H - 1):
        for j in (0, 3, 41, GRID.W - 1):
            expected = (-10.0 + (j + 0.5) * 0.5, -20.0 + (i + 0.5) * 0.75)
            assert centres[i, j].tolist() == pytest.approx(expected, abs=1e-5)


def test_metric_to_cell_puts_centres_at_half_integers():
    centres = GRID.cell_centres().double()
    cell = GRID.metric_to_cell(centres)
    jj, ii = torch.meshgrid(torch.arange(GRID.W), torch.arange(GRID.H), indexing="xy")
    torch.testing.assert_close(cell[..., 0], jj.double() + 0.5)
    torch.testing.assert_close(cell[..., 1], ii.double() + 0.5)
    # NumPy input gives the same numbers.
    np.testing.assert_allclose(GRID.metric_to_cell(centres.numpy()), cell.numpy())


def test_grid_sample_at_cell_centres_reads_that_cell():
    centres = GRID.cell_centres().double().reshape(-1, 2)
    expected = torch.arange(GRID.H * GRID.W, dtype=torch.float64)
    # Bilinear at a centre has weight 1 on that cell only.
    torch.testing.assert_close(sample(GRID, centres, "bilinear"), expected)
    torch.testing.assert_close(sample(GRID, centres, "nearest"), expected)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-10.0, 30.0, exclude_max=True), y=st.floats(-20.0, 4.0, exclude_max=True))
def test_grid_sample_nearest_reads_the_cell_containing_the_point(x, y):
    fx, fy = (x + 10.0) / 0.5, (y + 20.0) / 0.75
    # Points within a hair of a cell edge may round to either neighbour: skip them.
    if min(fx % 1, 1 - fx % 1, fy % 1, 1 - fy % 1) < 1e-6:
        return
    j, i = int(fx), int(fy)
    assert GRID.contains(torch.tensor([x, y])).item()
    assert sample(GRID, torch.tensor([[x, y]], dtype=torch.float64), "nearest").item() == i * GRID.W + j


def test_contains_is_half_open():
    pts = torch.tensor([[-10.0, -20.0], [30.0, 0.0], [0.0, 4.0], [29.999, 3.999], [-10.001, 0.0]])
    assert GRID.contains(pts).tolist() == [True, False, False, True, False]
    assert GRID.contains(pts.numpy()).tolist() == [True, False, False, True, False]


def test_bounds_that_do_not_tile_are_refused():
    with pytest.raises(ValueError, match=r"BEVGrid.xbound = \[-54.0, 54.0, 0.7\] spans 154.286 cells"):
        BEVGrid.from_bounds([-54.0, 54.0, 0.7], [-54.0, 54.0, 0.6])
    with pytest.raises(ValueError, match="BEVGrid.ybound .* needs finite min < max and step > 0"):
        BEVGrid.from_bounds([-54.0, 54.0, 0.6], [54.0, -54.0, 0.6])
    with pytest.raises(ValueError, match="BEVGrid.zbound must be"):
        BEVGrid.from_bounds([-54.0, 54.0, 0.6], [-54.0, 54.0, 0.6], [-10.0, 10.0])
    with pytest.raises(ValueError, match="spans 22.5 cells"):
        BEVGrid.from_bounds([-54.0, 54.0, 0.6], [-54.0, 54.0, 0.6]).downsample(8)
