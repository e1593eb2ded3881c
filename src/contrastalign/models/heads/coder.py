"""The box coder shared by the detection heads (and ContrastAlign's proposal heads).

A box ``(x, y, z, l, w, h, yaw, vx, vy)`` (LiDAR frame, gravity-centre z) is encoded relative
to a BEV cell ``(col, row)`` of a ``BEVGrid`` as the 10-vector

    (dx, dy, z, log l, log w, log h, sin yaw, cos yaw, vx, vy)

where ``(dx, dy)`` is the box centre minus the cell centre, in cells:
``dx = (x - x_min) / cell_x - (col + 0.5)``. ``decode`` is the exact inverse (yaw comes back
wrapped to (-pi, pi]). NaN velocities stay NaN (the losses mask them).
"""

from __future__ import annotations

import torch
from torch import Tensor

from contrastalign.geometry.grid import BEVGrid

__all__ = ["BoxCoder", "CODE_SIZE", "CODE_FIELDS"]

CODE_SIZE = 10
CODE_FIELDS = ("dx", "dy", "z", "log_l", "log_w", "log_h", "sin", "cos", "vx", "vy")


class BoxCoder:
    """Encode / decode boxes relative to cells of ``grid`` (see the module docstring)."""

    def __init__(self, grid: BEVGrid):
        self.grid = grid

    def cell_coords(self, xy: Tensor) -> Tensor:
        """Metric (..., 2) xy -> continuous (col, row); cell (i, j)'s centre is at (j + 0.5, i + 0.5)."""
        g = self.grid
        return torch.stack([(xy[..., 0] - g.xbound[0]) / g.dx, (xy[..., 1] - g.ybound[0]) / g.dy], -1)

    def containing_cell(self, xy: Tensor) -> Tensor:
        """(..., 2) int64 (col, row) of the cell containing each metric xy (not clipped to the grid)."""
        return torch.floor(self.cell_coords(xy)).long()

    def encode(self, boxes: Tensor, cells: Tensor) -> Tensor:
        """(..., 9) boxes and (..., 2) (col, row) cells -> (..., 10) codes."""
        if boxes.shape[-1] != 9:
            raise ValueError(
                f"boxes must be (..., 9) (x, y, z, l, w, h, yaw, vx, vy), got {tuple(boxes.shape)}"
            )
        offset = self.cell_coords(boxes[..., :2]) - (cells.to(boxes.dtype) + 0.5)
        return torch.cat(
            [
                offset,
                boxes[..., 2:3],
                torch.log(boxes[..., 3:6]),
                torch.sin(boxes[..., 6:7]),
                torch.cos(boxes[..., 6:7]),
                boxes[..., 7:9],
            ],
            -1,
        )

    def decode(self, codes: Tensor, cells: Tensor) -> Tensor:
        """(..., 10) codes and (..., 2) (col, row) cells (int or float) -> (..., 9) boxes."""
        if codes.shape[-1] != CODE_SIZE:
            raise ValueError(f"codes must be (..., {CODE_SIZE}) {CODE_FIELDS}, got {tuple(codes.shape)}")
        g = self.grid
        centre = cells.to(codes.dtype) + 0.5 + codes[..., 0:2]
        x = centre[..., 0:1] * g.dx + g.xbound[0]
        y = centre[..., 1:2] * g.dy + g.ybound[0]
        yaw = torch.atan2(codes[..., 6:7], codes[..., 7:8])
        return torch.cat([x, y, codes[..., 2:3], torch.exp(codes[..., 3:6]), yaw, codes[..., 8:10]], -1)
