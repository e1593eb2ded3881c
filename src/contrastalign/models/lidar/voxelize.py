"""Vectorised voxelisation of padded point clouds into pillars (torch, any device).

A pillar is a column of the point-cloud range: ``pillar_size = (px, py)`` in x and y, and the
whole z range. Point ``p = (x, y, z, ...)`` of the LiDAR frame falls into column
``col = floor((x - x_min) / px)`` and row ``row = floor((y - y_min) / py)`` (float32
arithmetic, rows = y and columns = x as for every BEV tensor). It is kept when
``0 <= col < nx``, ``0 <= row < ny``, ``z_min <= z < z_max``, all of its features are finite
and its ``mask`` entry is True.

Deterministic truncation rule (the same on every device):
- pillars of a sample are numbered in the order of their *first* point in the input;
  only the first ``max_pillars`` of each sample are kept;
- points of a pillar keep their input order; only the first ``max_points_per_pillar`` are kept.

The result is flat (no padding): the kept points, each with the index of its pillar, sorted by
pillar and then by input order. ``Pillars.dense()`` gives the usual padded
``(P, max_points_per_pillar, C)`` layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Pillars", "voxelize", "pillar_grid_shape"]


@dataclass
class Pillars:
    """Pillars of a batch of B point clouds.

    Attributes:
        points: (K, C) kept points, LiDAR frame, sorted by pillar and then by input order.
        point_pillar: (K,) int64 index of each point's pillar in ``coords``.
        point_rank: (K,) int64 position of each point inside its pillar (0-based).
        coords: (P, 3) int64 ``(batch, row, col)`` of each pillar; pillars of sample b come
            before those of sample b + 1, each sample's in the order of their first point.
        num_points: (P,) int64 kept points per pillar (1 .. max_points_per_pillar).
        grid_shape: (ny, nx) pillar rows and columns.
        max_points_per_pillar: the truncation limit used.
    """

    points: Tensor
    point_pillar: Tensor
    point_rank: Tensor
    coords: Tensor
    num_points: Tensor
    grid_shape: tuple[int, int]
    max_points_per_pillar: int

    @property
    def num_pillars(self) -> int:
        return int(self.coords.shape[0])

    def dense(self) -> Tensor:
        """(P, max_points_per_pillar, C) points, zero-padded after each pillar's ``num_points``."""
        out = self.points.new_zeros(self.num_pillars, self.max_points_per_pillar, self.points.shape[1])
        out[self.point_pillar, self.point_rank] = self.points
        return out


def pillar_grid_shape(point_cloud_range: Sequence[float], pillar_size: Sequence[float]) -> tuple[int, int]:
    """(ny, nx) pillars covering ``point_cloud_range`` [x0, y0, z0, x1, y1, z1] at ``pillar_size`` (px, py).

    Raises ``ValueError`` unless the range is a whole number of pillars in x and y.
    """
    pcr = [float(v) for v in point_cloud_range]
    if len(pcr) != 6:
        raise ValueError(f"point_cloud_range must be [x_min, y_min, z_min, x_max, y_max, z_max], got {pcr}")
    if len(pillar_size) != 2 or min(pillar_size) <= 0:
        raise ValueError(
            f"pillar_size must be two positive numbers (px, py) in metres, got {list(pillar_size)}"
        )
    shape = []
    for axis, (lo, hi, step) in enumerate(
        ((pcr[1], pcr[4], pillar_size[1]), (pcr[0], pcr[3], pillar_size[0]))
    ):
        n = (hi - lo) / step
        if hi <= lo or abs(n - round(n)) > 1e-4:
            name = "y" if axis == 0 else "x"
            raise ValueError(
                f"point_cloud_range {name} extent [{lo}, {hi}] is not a whole number of pillars of "
                f"{step} m ({n:.4f}); change pillar_size or point_cloud_range"
            )
        shape.append(int(round(n)))
    if pcr[5] <= pcr[2]:
        raise ValueError(f"point_cloud_range z extent [{pcr[2]}, {pcr[5]}] is empty; z_max must exceed z_min")
    return shape[0], shape[1]


def voxelize(
    points: Tensor,
    mask: Tensor,
    point_cloud_range: Sequence[float],
    pillar_size: Sequence[float],
    max_points_per_pillar: int,
    max_pillars: int,
) -> Pillars:
    """Group padded point clouds into pillars (see the module docstring for the rule).

    Args:
        points: (B, N, C) float, C >= 3, ``(x, y, z, ...)`` in the LiDAR frame.
        mask: (B, N) bool, True for real points (``Batch.points_mask``).
        point_cloud_range: [x_min, y_min, z_min, x_max, y_max, z_max] metres.
        pillar_size: (px, py) metres.
        max_points_per_pillar: points kept per pillar (first ones in input order).
        max_pillars: pillars kept per sample (first ones by first point).

    Returns:
        ``Pillars`` (flat); empty tensors when no point is kept.
    """
    if points.ndim != 3 or points.shape[-1] < 3:
        raise ValueError(f"points must have shape (B, N, C>=3), got {tuple(points.shape)}")
    if mask.shape != points.shape[:2]:
        raise ValueError(
            f"points_mask must have shape {tuple(points.shape[:2])} (B, N), got {tuple(mask.shape)}"
        )
    if max_points_per_pillar < 1 or max_pillars < 1:
        raise ValueError(
            f"max_points_per_pillar ({max_points_per_pillar}) and max_pillars ({max_pillars}) must be >= 1"
        )
    ny, nx = pillar_grid_shape(point_cloud_range, pillar_size)
    B, N, C = points.shape
    device = points.device
    x0, y0, z0, _, _, z1 = (float(v) for v in point_cloud_range)
    p = points.float()
    col = torch.floor((p[..., 0] - x0) / float(pillar_size[0]))
    row = torch.floor((p[..., 1] - y0) / float(pillar_size[1]))
    z = p[..., 2]
    valid = (
        mask.bool()
        & torch.isfinite(p).all(-1)
        & (col >= 0)
        & (col < nx)
        & (row >= 0)
        & (row < ny)
        & (z >= z0)
        & (z < z1)
    )
    # Flat index b * N + n of every valid point: ascending = batch first, then input order.
    flat = valid.reshape(-1).nonzero().squeeze(1)
    cells = ny * nx
    batch_idx = torch.div(flat, N, rounding_mode="floor")
    key = batch_idx * cells + row.reshape(-1)[flat].long() * nx + col.reshape(-1)[flat].long()
    if flat.numel() == 0:
        return _empty(points, (ny, nx), max_points_per_pillar)

    uniq, inverse = torch.unique(key, return_inverse=True)
    order_in_flat = torch.arange(flat.numel(), device=device)
    first = torch.full((uniq.numel(),), flat.numel(), dtype=torch.long, device=device)
    first = first.scatter_reduce(0, inverse, order_in_flat, reduce="amin")
    # Renumber pillars by first point; since ``flat`` is batch-major, so are the pillars.
    by_first = torch.argsort(first)
    new_id = torch.empty_like(by_first)
    new_id[by_first] = torch.arange(by_first.numel(), device=device)
    pillar_key = uniq[by_first]
    pillar_batch = torch.div(pillar_key, cells, rounding_mode="floor")
    point_pillar = new_id[inverse]

    per_batch = torch.bincount(pillar_batch, minlength=B)
    batch_start = torch.cumsum(per_batch, 0) - per_batch
    rank_in_batch = torch.arange(pillar_key.numel(), device=device) - batch_start[pillar_batch]
    keep_pillar = rank_in_batch < max_pillars

    # A stable sort by pillar keeps input order inside each pillar.
    sorted_pillar, perm = torch.sort(point_pillar, stable=True)
    per_pillar = torch.bincount(point_pillar, minlength=pillar_key.numel())
    pillar_start = torch.cumsum(per_pillar, 0) - per_pillar
    rank = torch.arange(perm.numel(), device=device) - pillar_start[sorted_pillar]
    keep_point = (rank < max_points_per_pillar) & keep_pillar[sorted_pillar]

    remap = torch.cumsum(keep_pillar.long(), 0) - 1
    kept_pillar_key = pillar_key[keep_pillar]
    within = kept_pillar_key % cells
    coords = torch.stack(
        [
            torch.div(kept_pillar_key, cells, rounding_mode="floor"),
            torch.div(within, nx, rounding_mode="floor"),
            within % nx,
        ],
        1,
    )
    return Pillars(
        points=points.reshape(B * N, C)[flat[perm[keep_point]]],
        point_pillar=remap[sorted_pillar[keep_point]],
        point_rank=rank[keep_point],
        coords=coords,
        num_points=per_pillar[keep_pillar].clamp(max=max_points_per_pillar),
        grid_shape=(ny, nx),
        max_points_per_pillar=max_points_per_pillar,
    )


def _empty(points: Tensor, grid_shape: tuple[int, int], max_points: int) -> Pillars:
    long = torch.zeros(0, dtype=torch.long, device=points.device)
    return Pillars(
        points=points.new_zeros(0, points.shape[-1]),
        point_pillar=long,
        point_rank=long.clone(),
        coords=long.new_zeros(0, 3),
        num_points=long.clone(),
        grid_shape=grid_shape,
        max_points_per_pillar=max_points,
    )
