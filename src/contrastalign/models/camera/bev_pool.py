"""BEV pooling: sum frustum-point features into BEV voxels (pure PyTorch, CPU and CUDA).

Every implementation has one signature::

    pool(feats: (P, C), coords: (P, 4) int64 [b, z, y, x], B, Z, H, W) -> (B, Z * C, H, W)

``coords`` are voxel indices of the pooling grid (rows = y, columns = x, as
``geometry/grid.py``). Points whose index falls outside ``[0, B) x [0, Z) x [0, H) x [0, W)``
are dropped. Features that land in one voxel are summed. z is collapsed into channels
z-major (channel ``z * C + c``), as BEVFusion's ``torch.cat(x.unbind(dim=2), 1)``.

- ``bev_pool_naive``: ``index_put_(accumulate=True)`` over flat voxel ranks; the reference.
- ``bev_pool_sort_interval``: BEVFusion/LSS's "cumsum trick": sort by rank, cumulative sum,
  take the sums at interval ends. Its float32 prefix sums lose precision on long inputs
  (absolute error grows with the running total); it is here for comparison.
- ``bev_pool_fast`` / ``PoolIndex``: one ``index_add_`` with precomputed destination rows.
  Out-of-range points go to a spare "trash" row (so the features need no gather) unless few
  points are kept, in which case the kept ones are gathered first. ``PlanCache`` keeps the
  ``PoolIndex`` while the calibration that produced the coordinates is unchanged, which
  skips the frustum geometry and the rank computation on every forward after the first.

LSS features are an outer product, ``feats[p] = depth[p] * context[pixel(p)]``. ``SplatPlan``
(``view_transform.bev_pool: fused``) pools that product without building the (P, C) volume:
the BEV is a sparse (cells x pixels) matrix, with the depth probabilities as its values, times
the (pixels x C) context. Its CSR structure is cached like ``PoolIndex``; the product and its
gradients are ``torch.sparse.mm`` and ``torch.sparse.sampled_addmm``. It reads about a tenth of
the bytes that pooling a materialised volume must read.

Lower-precision features (float16/bfloat16, e.g. under autocast) are accumulated and returned
in float32: half-precision atomics lose low-order contributions when many points share a voxel.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from contrastalign.geometry.grid import BEVGrid

__all__ = [
    "POOL_IMPLS",
    "PlanCache",
    "PoolIndex",
    "SplatPlan",
    "bev_splat",
    "bev_pool",
    "bev_pool_fast",
    "bev_pool_naive",
    "bev_pool_sort_interval",
    "metric_to_coords",
]

# Below this fraction of in-range points, gathering the kept rows first moves fewer bytes
# than letting ``index_add_`` read every row and dump the out-of-range ones in a trash row.
_GATHER_BELOW_KEPT_FRACTION = 0.5


def _acc_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _check(feats: torch.Tensor, coords: torch.Tensor, dims: Sequence[int]) -> None:
    if feats.ndim != 2:
        raise ValueError(f"bev_pool: feats must be (P, C), got shape {tuple(feats.shape)}")
    if coords.ndim != 2 or coords.shape[1] != 4 or coords.shape[0] != feats.shape[0]:
        raise ValueError(
            f"bev_pool: coords must be (P, 4) [b, z, y, x] with P = {feats.shape[0]} (feats rows), "
            f"got shape {tuple(coords.shape)}"
        )
    if coords.dtype.is_floating_point or coords.dtype == torch.bool:
        raise ValueError(f"bev_pool: coords must be an integer tensor, got {coords.dtype}")
    if any(int(d) <= 0 for d in dims):
        raise ValueError(f"bev_pool: B, Z, H, W must be positive, got {tuple(int(d) for d in dims)}")


def _flat_ranks(coords: torch.Tensor, B: int, Z: int, H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(P, 4) [b, z, y, x] -> (ranks (P,) int64, kept (P,) bool). Ranks of dropped points are 0."""
    c = coords.long()
    b, z, y, x = c.unbind(1)
    kept = (b >= 0) & (b < B) & (z >= 0) & (z < Z) & (y >= 0) & (y < H) & (x >= 0) & (x < W)
    ranks = ((b * Z + z) * H + y) * W + x
    return torch.where(kept, ranks, torch.zeros_like(ranks)), kept


def _to_bev(flat: torch.Tensor, B: int, Z: int, H: int, W: int) -> torch.Tensor:
    """(B*Z*H*W, C) voxel rows -> (B, Z*C, H, W), z-major channels."""
    C = flat.shape[1]
    return flat.view(B, Z, H, W, C).permute(0, 1, 4, 2, 3).reshape(B, Z * C, H, W)


def bev_pool_naive(feats: torch.Tensor, coords: torch.Tensor, B: int, Z: int, H: int, W: int) -> torch.Tensor:
    """Reference sum-pool: ``index_put_(accumulate=True)`` of the kept rows. See module docstring."""
    _check(feats, coords, (B, Z, H, W))
    ranks, kept = _flat_ranks(coords, B, Z, H, W)
    out = feats.new_zeros((B * Z * H * W, feats.shape[1]), dtype=_acc_dtype(feats.dtype))
    out = out.index_put((ranks[kept],), feats[kept].to(out.dtype), accumulate=True)
    return _to_bev(out, B, Z, H, W)


def bev_pool_sort_interval(
    feats: torch.Tensor, coords: torch.Tensor, B: int, Z: int, H: int, W: int
) -> torch.Tensor:
    """Sum-pool by sorting ranks and differencing a cumulative sum at interval ends.

    The idea of BEVFusion's (and LSS's QuickCumsum) pooling, written with autograd-able ops.
    """
    _check(feats, coords, (B, Z, H, W))
    ranks, kept = _flat_ranks(coords, B, Z, H, W)
    C = feats.shape[1]
    out = feats.new_zeros((B * Z * H * W, C), dtype=_acc_dtype(feats.dtype))
    ranks, x = ranks[kept], feats[kept].to(out.dtype)
    if ranks.numel() == 0:
        return _to_bev(out + x.sum() * 0, B, Z, H, W)
    ranks, order = torch.sort(ranks)
    csum = x[order].cumsum(0)
    is_end = torch.ones_like(ranks, dtype=torch.bool)
    is_end[:-1] = ranks[1:] != ranks[:-1]
    ends = csum[is_end]
    sums = torch.cat([ends[:1], ends[1:] - ends[:-1]], 0)
    out = out.index_put((ranks[is_end],), sums)
    return _to_bev(out, B, Z, H, W)


@dataclass(frozen=True)
class PoolIndex:
    """Precomputed scatter plan for one set of voxel coordinates.

    rows: (P,) int64 destination row of every input point, with dropped points sent to the
        trash row ``B*Z*H*W`` -- or, when ``gather`` is set, (P_kept,) rows of the kept points.
    gather: (P_kept,) int64 indices of the kept points, or None (no gather needed).
    num_points: P, the number of rows ``pool`` expects.
    """

    rows: torch.Tensor
    gather: torch.Tensor | None
    num_points: int
    num_kept: int
    B: int
    Z: int
    H: int
    W: int

    @staticmethod
    def from_coords(coords: torch.Tensor, B: int, Z: int, H: int, W: int) -> PoolIndex:
        """Plan for (P, 4) [b, z, y, x] integer coordinates."""
        if coords.ndim != 2 or coords.shape[1] != 4:
            raise ValueError(f"PoolIndex: coords must be (P, 4) [b, z, y, x], got {tuple(coords.shape)}")
        ranks, kept = _flat_ranks(coords, B, Z, H, W)
        P = int(coords.shape[0])
        n_kept = int(kept.sum())
        if P and n_kept < _GATHER_BELOW_KEPT_FRACTION * P:
            gather = torch.nonzero(kept).squeeze(1)
            rows = ranks[gather]
        else:
            gather = None
            rows = torch.where(kept, ranks, torch.full_like(ranks, B * Z * H * W))
        return PoolIndex(rows.contiguous(), gather, P, n_kept, B, Z, H, W)

    def pool(self, feats: torch.Tensor) -> torch.Tensor:
        """(P, C) features in the order of the coordinates -> (B, Z*C, H, W)."""
        if feats.ndim != 2 or feats.shape[0] != self.num_points:
            raise ValueError(
                f"PoolIndex.pool: feats must be ({self.num_points}, C) to match the cached coordinates, "
                f"got {tuple(feats.shape)}"
            )
        cells = self.B * self.Z * self.H * self.W
        dtype = _acc_dtype(feats.dtype)
        src = feats if self.gather is None else feats.index_select(0, self.gather)
        src = src.to(dtype)
        # One spare row receives the dropped points in the no-gather plan.
        out = feats.new_zeros((cells + (self.gather is None), feats.shape[1]), dtype=dtype)
        out = out.index_add(0, self.rows, src)
        return _to_bev(out[:cells], self.B, self.Z, self.H, self.W)


def bev_pool_fast(feats: torch.Tensor, coords: torch.Tensor, B: int, Z: int, H: int, W: int) -> torch.Tensor:
    """Sum-pool with one ``index_add_`` (builds a ``PoolIndex``; cache it to skip that step)."""
    _check(feats, coords, (B, Z, H, W))
    return PoolIndex.from_coords(coords, B, Z, H, W).pool(feats)


POOL_IMPLS: dict[str, Callable[..., torch.Tensor]] = {
    "naive": bev_pool_naive,
    "sort_interval": bev_pool_sort_interval,
    "fast": bev_pool_fast,
}


def bev_pool(
    feats: torch.Tensor, coords: torch.Tensor, B: int, Z: int, H: int, W: int, impl: str = "fast"
) -> torch.Tensor:
    """Dispatch to one of ``POOL_IMPLS`` by name (``view_transform.bev_pool``)."""
    if impl not in POOL_IMPLS:
        raise ValueError(f"unknown bev_pool implementation {impl!r}; choose one of {sorted(POOL_IMPLS)}")
    return POOL_IMPLS[impl](feats, coords, B, Z, H, W)


def metric_to_coords(points: torch.Tensor, grid: BEVGrid) -> torch.Tensor:
    """(B, M, 3) metric LiDAR-frame points -> (B*M, 4) int64 voxel coords [b, z, y, x].

    Voxel index = floor((p - min) / step) per axis (so a point just below a bound is dropped,
    unlike a truncating ``.long()``). Out-of-range and non-finite points get indices outside
    the grid, which the pooling drops.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"metric_to_coords: points must be (B, M, 3), got {tuple(points.shape)}")
    B, M = points.shape[:2]
    lo = torch.tensor(
        [grid.xbound[0], grid.ybound[0], grid.zbound[0]], dtype=points.dtype, device=points.device
    )
    step = torch.tensor(
        [grid.xbound[2], grid.ybound[2], grid.zbound[2]], dtype=points.dtype, device=points.device
    )
    cell = torch.floor((points - lo) / step)
    # Non-finite points (and absurdly far ones) must not overflow the int64 cast.
    cell = torch.nan_to_num(cell, nan=-1.0, posinf=-1.0, neginf=-1.0).clamp_(-1, 2**30)
    cell = cell.long()
    b = torch.arange(B, device=points.device).view(B, 1, 1).expand(B, M, 1)
    return torch.cat([b, cell[..., 2:3], cell[..., 1:2], cell[..., 0:1]], -1).reshape(B * M, 4)


class PlanCache:
    """Keeps the pooling plan of the last calibration and rebuilds it only when that changes.

    ``get(key, build)`` compares every tensor of ``key`` with the cached copies (``torch.equal``,
    which also requires equal shapes) and every other item by ``==``; on any difference it
    calls ``build()`` and caches the result with detached copies of the key. ``hits`` and
    ``misses`` count the outcomes (for tests and benchmarks).
    """

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._value: Any = None
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _same(a: tuple, b: tuple) -> bool:
        if len(a) != len(b):
            return False
        for x, y in zip(a, b):
            if isinstance(x, torch.Tensor) or isinstance(y, torch.Tensor):
                if not (
                    isinstance(x, torch.Tensor)
                    and isinstance(y, torch.Tensor)
                    and x.device == y.device
                    and x.dtype == y.dtype
                    and torch.equal(x, y)
                ):
                    return False
            elif x != y:
                return False
        return True

    def get(self, key: tuple, build: Callable[[], Any]) -> Any:
        if self._value is not None and self._key is not None and self._same(self._key, key):
            self.hits += 1
            return self._value
        self.misses += 1
        value = build()
        self._key = tuple(k.detach().clone() if isinstance(k, torch.Tensor) else k for k in key)
        self._value = value
        return value

    def clear(self) -> None:
        self._key = None
        self._value = None


# ---------------------------------------------------------------- fused depth x context splat
def _csr(crow: torch.Tensor, col: torch.Tensor, values: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    # The structure comes from our own sorted ranks, so the invariant checks are skipped; the
    # "beta" notice torch prints on the first CSR tensor of a process is noise here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, values, size=size, check_invariants=False)


def _crow(sorted_rows: torch.Tensor, n_rows: int) -> torch.Tensor:
    crow = torch.zeros(n_rows + 1, dtype=torch.long, device=sorted_rows.device)
    crow[1:] = torch.bincount(sorted_rows, minlength=n_rows).cumsum(0)
    return crow


@dataclass(frozen=True)
class SplatPlan:
    """CSR structure of the splat matrix S (cells x pixels): ``bev = S @ context``, where
    ``S[rank(p), pixel(p)] += depth[p]`` over the in-range frustum points p.

    order: (K,) int64, the kept points sorted by destination cell (S's nonzeros, CSR order).
    crow, col: CSR row pointers (cells + 1,) and pixel columns (K,) of S.
    order_t, crow_t, col_t: the same for S^T (pixels x cells); ``order_t`` permutes S's
        nonzeros into S^T's order.
    """

    order: torch.Tensor
    crow: torch.Tensor
    col: torch.Tensor
    order_t: torch.Tensor
    crow_t: torch.Tensor
    col_t: torch.Tensor
    num_points: int
    num_pixels: int
    B: int
    Z: int
    H: int
    W: int

    @staticmethod
    def from_coords(
        coords: torch.Tensor, pixel: torch.Tensor, num_pixels: int, B: int, Z: int, H: int, W: int
    ) -> SplatPlan:
        """Plan for (P, 4) [b, z, y, x] voxel coords and the (P,) pixel (context row) of each point."""
        if coords.ndim != 2 or coords.shape[1] != 4 or pixel.shape != coords.shape[:1]:
            raise ValueError(
                f"SplatPlan: coords must be (P, 4) and pixel (P,), got {tuple(coords.shape)} and {tuple(pixel.shape)}"
            )
        ranks, kept = _flat_ranks(coords, B, Z, H, W)
        idx = torch.nonzero(kept).squeeze(1)
        rows, by_row = torch.sort(ranks[idx], stable=True)
        order = idx[by_row]
        col = pixel[order].long()
        if col.numel() and (int(col.min()) < 0 or int(col.max()) >= num_pixels):
            raise ValueError(f"SplatPlan: pixel indices must lie in [0, {num_pixels})")
        col_sorted, order_t = torch.sort(col, stable=True)
        return SplatPlan(
            order=order,
            crow=_crow(rows, B * Z * H * W),
            col=col,
            order_t=order_t,
            crow_t=_crow(col_sorted, num_pixels),
            col_t=rows[order_t],
            num_points=int(coords.shape[0]),
            num_pixels=int(num_pixels),
            B=B,
            Z=Z,
            H=H,
            W=W,
        )

    def splat(self, depth: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(P,) depth weights and (num_pixels, C) context -> (B, Z*C, H, W) sum-pooled BEV.

        Equals ``PoolIndex.pool(depth[:, None] * context[pixel])`` without forming that product.
        Computed in float32 (or float64 for float64 inputs).
        """
        if depth.shape != (self.num_points,) or context.ndim != 2 or context.shape[0] != self.num_pixels:
            raise ValueError(
                f"SplatPlan.splat: depth must be ({self.num_points},) and context ({self.num_pixels}, C), "
                f"got {tuple(depth.shape)} and {tuple(context.shape)}"
            )
        dtype = torch.float64 if context.dtype == torch.float64 else torch.float32
        with torch.autocast(device_type=context.device.type, enabled=False):
            vals = depth.to(dtype).index_select(0, self.order)
            out = _SplatFn.apply(vals, context.to(dtype), self)
        return _to_bev(out, self.B, self.Z, self.H, self.W)


class _SplatFn(torch.autograd.Function):
    """out = S(vals) @ context; d/dcontext = S^T @ g; d/dvals = g[row] . context[col] (SDDMM)."""

    @staticmethod
    def forward(ctx, vals: torch.Tensor, context: torch.Tensor, plan: SplatPlan) -> torch.Tensor:
        cells = plan.B * plan.Z * plan.H * plan.W
        ctx.save_for_backward(vals, context)
        ctx.plan = plan
        return torch.sparse.mm(_csr(plan.crow, plan.col, vals, (cells, plan.num_pixels)), context)

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        vals, context = ctx.saved_tensors
        plan: SplatPlan = ctx.plan
        cells = plan.B * plan.Z * plan.H * plan.W
        g = g.contiguous()
        g_vals = g_context = None
        if ctx.needs_input_grad[1]:
            st = _csr(plan.crow_t, plan.col_t, vals.index_select(0, plan.order_t), (plan.num_pixels, cells))
            g_context = torch.sparse.mm(st, g)
        if ctx.needs_input_grad[0]:
            pattern = _csr(plan.crow, plan.col, vals.detach(), (cells, plan.num_pixels))
            g_vals = torch.sparse.sampled_addmm(pattern, g, context.t().contiguous(), beta=0.0).values()
        return g_vals, g_context, None


def bev_splat(
    depth: torch.Tensor,
    context: torch.Tensor,
    pixel: torch.Tensor,
    coords: torch.Tensor,
    B: int,
    Z: int,
    H: int,
    W: int,
) -> torch.Tensor:
    """Sum-pool ``depth[p] * context[pixel[p]]`` by voxel ``coords[p]``: (P,), (N_pix, C), (P,),
    (P, 4) -> (B, Z*C, H, W). Builds a ``SplatPlan``; cache it to skip that step."""
    return SplatPlan.from_coords(coords, pixel, context.shape[0], B, Z, H, W).splat(depth, context)
