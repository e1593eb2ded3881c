"""The BEV grid: one place for the cell <-> metre conventions.

A BEV tensor has shape (B, C, H, W): rows index y, columns index x. Cell (i, j) is centred at
``(x_min + (j + 0.5) * dx, y_min + (i + 0.5) * dy)``. ``xbound``/``ybound``/``zbound`` are
``[min, max, step]`` as in BEVFusion; ``max - min`` must be a whole number of steps, so that the
cells tile the extent exactly and ``grid_sample`` coordinates agree with the cell centres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["BEVGrid"]


@dataclass(frozen=True)
class BEVGrid:
    xbound: tuple[float, float, float]
    ybound: tuple[float, float, float]
    zbound: tuple[float, float, float] = (-10.0, 10.0, 20.0)

    def __post_init__(self) -> None:
        for name in ("xbound", "ybound", "zbound"):
            bound = getattr(self, name)
            if len(bound) != 3:
                raise ValueError(f"BEVGrid.{name} must be [min, max, step], got {list(bound)}")
            lo, hi, step = (float(v) for v in bound)
            if not (np.isfinite([lo, hi, step]).all() and hi > lo and step > 0):
                raise ValueError(f"BEVGrid.{name} = {list(bound)} needs finite min < max and step > 0")
            cells = (hi - lo) / step
            if abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
                raise ValueError(
                    f"BEVGrid.{name} = {list(bound)} spans {cells:.6g} cells; choose a step that divides "
                    f"max - min (e.g. {(hi - lo) / max(1, round(cells)):.6g}) so that the cells tile the extent"
                )

    @staticmethod
    def from_bounds(
        xbound: Sequence[float], ybound: Sequence[float], zbound: Sequence[float] = (-10.0, 10.0, 20.0)
    ) -> BEVGrid:
        return BEVGrid(
            tuple(float(v) for v in xbound), tuple(float(v) for v in ybound), tuple(float(v) for v in zbound)
        )

    @property
    def W(self) -> int:
        return int(round((self.xbound[1] - self.xbound[0]) / self.xbound[2]))

    @property
    def H(self) -> int:
        return int(round((self.ybound[1] - self.ybound[0]) / self.ybound[2]))

    @property
    def Z(self) -> int:
        return int(round((self.zbound[1] - self.zbound[0]) / self.zbound[2]))

    @property
    def dx(self) -> float:
        return self.xbound[2]

    @property
    def dy(self) -> float:
        return self.ybound[2]

    def downsample(self, factor: int) -> BEVGrid:
        """The same extent with cells ``factor`` times larger in x and y."""
        return BEVGrid(
            (self.xbound[0], self.xbound[1], self.xbound[2] * factor),
            (self.ybound[0], self.ybound[1], self.ybound[2] * factor),
            self.zbound,
        )

    def cell_centres(self, device: torch.device | str | None = None) -> torch.Tensor:
        """(H, W, 2) metric (x, y) of every cell centre."""
        xs = self.xbound[0] + (torch.arange(self.W, device=device, dtype=torch.float32) + 0.5) * self.dx
        ys = self.ybound[0] + (torch.arange(self.H, device=device, dtype=torch.float32) + 0.5) * self.dy
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([xx, yy], -1)

    def metric_to_cell(self, xy):
        """Continuous cell coordinates (col, row) of metric (..., 2) xy; centres are at +0.5."""
        if isinstance(xy, torch.Tensor):
            col = (xy[..., 0] - self.xbound[0]) / self.dx
            row = (xy[..., 1] - self.ybound[0]) / self.dy
            return torch.stack([col, row], -1)
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack(
            [(xy[..., 0] - self.xbound[0]) / self.dx, (xy[..., 1] - self.ybound[0]) / self.dy], -1
        )

    def metric_to_normalized(self, xy: torch.Tensor) -> torch.Tensor:
        """Metric (..., 2) xy -> ``grid_sample`` coordinates in [-1, 1] (align_corners=False)."""
        x = (xy[..., 0] - self.xbound[0]) / (self.xbound[1] - self.xbound[0]) * 2 - 1
        y = (xy[..., 1] - self.ybound[0]) / (self.ybound[1] - self.ybound[0]) * 2 - 1
        return torch.stack([x, y], -1)

    def contains(self, xy) -> np.ndarray | torch.Tensor:
        """Bool mask of (..., 2) xy inside the grid's extent (half-open)."""
        x, y = xy[..., 0], xy[..., 1]
        return (x >= self.xbound[0]) & (x < self.xbound[1]) & (y >= self.ybound[0]) & (y < self.ybound[1])
