"""Exact IoU of rotated boxes (torch): BEV footprints and 3-D boxes.

Boxes are ``(K, >=7)`` tensors in the ``(x, y, z, l, w, h, yaw, ...)`` convention of
``geometry/boxes.py`` (LiDAR frame, z is the gravity centre, l along the heading, yaw about +z
with 0 along +x). Only ``x, y, l, w, yaw`` (columns 0, 1, 3, 4, 6) enter the BEV IoU; the 3-D
IoU also uses ``z, h`` (columns 2, 5). Extra columns (velocity) are ignored.

Method: for every candidate pair, box A's footprint is expressed in box B's own frame, where B
is the axis-aligned rectangle ``[-l_b/2, l_b/2] x [-w_b/2, w_b/2]``; A is clipped by B's four
half-planes (Sutherland-Hodgman) and the clipped convex polygon's area comes from the shoelace
formula. Working in B's frame keeps the arithmetic near the origin, so float32 stays accurate
for boxes far from the sensor. Everything is vectorised over pairs: the only Python loops run
over B's 4 edges and over fixed-size chunks of pairs (which bound memory).

Pairs whose axis-aligned bounding boxes do not overlap are skipped (their IoU is exactly 0),
so cost grows with the number of overlapping pairs, not with ``N x M``.

Works on any device, in float32 and float64 (half precision is computed in float32 and cast
back). No in-place operation touches the inputs, and the result is differentiable almost
everywhere with respect to all box parameters (it is piecewise smooth: the gradient is exact
except where a vertex crosses an edge, and is 0 for pairs that do not overlap).

Boxes with ``l <= 0`` or ``w <= 0`` have an empty footprint: their IoU with anything is 0.
A box with a non-finite parameter gets NaN in its row or column (never a silent 0).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["rotated_iou_bev", "rotated_iou_bev_pairwise", "rotated_iou_3d", "bev_intersection_area"]

# Pairs processed at once by the exact clipping (about 1 KB of temporaries per pair), and pairs
# screened at once by the bounding-box pre-check (about 50 B per pair).
DEFAULT_CHUNK_PAIRS = 1 << 16
_PRECHECK_PAIRS = 1 << 20
# Unit-square corners, counter-clockwise from front-left as in ``boxes.bev_corners``.
_CORNER_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))
# The clipped polygon has at most 4 + 4 vertices (each half-plane adds at most one).
_MAX_VERTICES = 8


def _check_boxes(boxes: Tensor, name: str, min_cols: int = 7) -> None:
    if not isinstance(boxes, Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor of shape (K, >={min_cols}), got {type(boxes).__name__}"
        )
    if boxes.ndim != 2 or boxes.shape[1] < min_cols:
        raise ValueError(
            f"{name} must have shape (K, >={min_cols}) as (x, y, z, l, w, h, yaw, ...), "
            f"got {tuple(boxes.shape)}; reshape it to (-1, {max(min_cols, 7)})"
        )
    if not boxes.is_floating_point():
        raise TypeError(
            f"{name} must be a floating-point tensor, got {boxes.dtype}; convert it with .float()"
        )


def _check_pair(a: Tensor, b: Tensor) -> torch.dtype:
    """Validate both inputs; returns the dtype to compute in."""
    _check_boxes(a, "boxes_a")
    _check_boxes(b, "boxes_b")
    if a.device != b.device:
        raise ValueError(f"boxes_a is on {a.device} but boxes_b is on {b.device}; move both to one device")
    if a.dtype != b.dtype:
        raise TypeError(f"boxes_a is {a.dtype} but boxes_b is {b.dtype}; cast both to one dtype")
    return a.dtype if a.dtype in (torch.float32, torch.float64) else torch.float32


class _BEV:
    """Footprint parameters of K boxes: centre, half sizes, cos/sin of yaw, all (K,)."""

    def __init__(self, boxes: Tensor, dtype: torch.dtype):
        boxes = boxes.to(dtype)
        self.x, self.y = boxes[:, 0], boxes[:, 1]
        # A negative size would reverse the corner orientation; treat it as an empty footprint.
        self.hl = boxes[:, 3].clamp(min=0) / 2
        self.hw = boxes[:, 4].clamp(min=0) / 2
        self.c, self.s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
        self.finite = torch.isfinite(boxes[:, [0, 1, 3, 4, 6]]).all(dim=1)
        self.area = 4 * self.hl * self.hw
        # Half extents of the axis-aligned bounding box of the rotated footprint.
        self.ex = self.c.abs() * self.hl + self.s.abs() * self.hw
        self.ey = self.s.abs() * self.hl + self.c.abs() * self.hw

    def take(self, idx: Tensor) -> _BEV:
        out = _BEV.__new__(_BEV)
        for k in ("x", "y", "hl", "hw", "c", "s"):
            setattr(out, k, getattr(self, k)[idx])
        return out


def _aabb_overlap(a: _BEV, b: _BEV, ia: slice | Tensor, ib: slice | Tensor, outer: bool) -> Tensor:
    """Bool mask of pairs whose bounding boxes touch: (n, m) if ``outer`` else (n,)."""
    if outer:
        dx = (a.x[ia][:, None] - b.x[ib][None, :]).abs()
        dy = (a.y[ia][:, None] - b.y[ib][None, :]).abs()
        return (dx <= a.ex[ia][:, None] + b.ex[ib][None, :]) & (dy <= a.ey[ia][:, None] + b.ey[ib][None, :])
    dx = (a.x[ia] - b.x[ib]).abs()
    dy = (a.y[ia] - b.y[ib]).abs()
    return (dx <= a.ex[ia] + b.ex[ib]) & (dy <= a.ey[ia] + b.ey[ib])


def _clip_half_plane(poly: Tensor, dist: Tensor, max_out: int) -> Tensor:
    """Clip convex polygons by one half-plane each (Sutherland-Hodgman).

    Args:
        poly: (P, n, 2) closed polygons; unused trailing slots repeat the last vertex, so the
            cyclic vertex order (and the shoelace area) is unchanged by the padding.
        dist: (P, n) signed distance of every vertex to the clipping line, >= 0 inside.
        max_out: number of output slots (at most n + 1 vertices survive for a convex polygon).

    Returns:
        (P, max_out, 2) clipped polygons padded the same way. Where nothing is left, every slot
        holds one and the same point, a polygon of area 0 that later clips keep at area 0.
    """
    P, n, _ = poly.shape
    nxt = torch.roll(poly, -1, dims=1)
    dist_nxt = torch.roll(dist, -1, dims=1)
    inside, inside_nxt = dist >= 0, dist_nxt >= 0
    crosses = inside != inside_nxt
    # Only crossing edges use t; elsewhere the denominator may be 0, so keep it finite (and the
    # gradient free of NaN) by dividing by 1 instead.
    t = dist / torch.where(crosses, dist - dist_nxt, torch.ones_like(dist))
    hit = poly + t[..., None] * (nxt - poly)
    # Edge k emits [its crossing point, its end vertex if inside], in the polygon's order.
    cand = torch.stack([hit, nxt], dim=2).reshape(P, 2 * n, 2)
    keep = torch.stack([crosses, inside_nxt], dim=2).reshape(P, 2 * n)
    rank = keep.cumsum(dim=1)
    count = rank[:, -1:]
    # Slot j takes the (j+1)-th kept candidate; slots past the count repeat the last one.
    want = torch.minimum(torch.arange(1, max_out + 1, device=poly.device).expand(P, max_out), count).clamp(
        min=1
    )
    src = torch.searchsorted(rank, want).clamp(max=2 * n - 1)
    return torch.gather(cand, 1, src[..., None].expand(P, max_out, 2))


def _pair_intersection(a: _BEV, b: _BEV) -> Tensor:
    """(P,) BEV intersection areas of the aligned pairs (a[k], b[k])."""
    # A's centre and heading in B's frame; the relative yaw comes from the products of the
    # individual cos/sin so that large yaws lose no precision to a subtraction.
    dx, dy = a.x - b.x, a.y - b.y
    px = b.c * dx + b.s * dy
    py = -b.s * dx + b.c * dy
    c = a.c * b.c + a.s * b.s
    s = a.s * b.c - a.c * b.s
    signs = torch.tensor(_CORNER_SIGNS, dtype=px.dtype, device=px.device)  # (4, 2)
    lx = signs[:, 0] * a.hl[:, None]  # (P, 4)
    ly = signs[:, 1] * a.hw[:, None]
    poly = torch.stack(
        [px[:, None] + c[:, None] * lx - s[:, None] * ly, py[:, None] + s[:, None] * lx + c[:, None] * ly], -1
    )
    # B's four half-planes in its own frame: +x <= hl, +y <= hw, -x <= hl, -y <= hw.
    for axis, sign, half in ((0, 1.0, b.hl), (1, 1.0, b.hw), (0, -1.0, b.hl), (1, -1.0, b.hw)):
        dist = half[:, None] - sign * poly[..., axis]
        poly = _clip_half_plane(poly, dist, min(poly.shape[1] + 1, _MAX_VERTICES))
    x, y = poly[..., 0], poly[..., 1]
    area = 0.5 * (x * torch.roll(y, -1, dims=1) - torch.roll(x, -1, dims=1) * y).sum(dim=1)
    return area.clamp(min=0)


def _chunked_intersection(a: _BEV, b: _BEV, ia: Tensor, ib: Tensor, chunk_pairs: int) -> Tensor:
    """(P,) intersection areas of pairs (a[ia[k]], b[ib[k]]), in chunks of ``chunk_pairs``."""
    parts = [
        _pair_intersection(a.take(ia[k : k + chunk_pairs]), b.take(ib[k : k + chunk_pairs]))
        for k in range(0, ia.numel(), chunk_pairs)
    ]
    return torch.cat(parts) if parts else a.x.new_zeros(0)


def _check_chunk(chunk_pairs: int) -> None:
    if not isinstance(chunk_pairs, int) or chunk_pairs < 1:
        raise ValueError(f"chunk_pairs must be a positive int, got {chunk_pairs!r}")


def _intersection_matrix(a: _BEV, b: _BEV, chunk_pairs: int) -> Tensor:
    """(N, M) BEV intersection areas; only pairs whose bounding boxes touch are clipped."""
    N, M = a.x.shape[0], b.x.shape[0]
    inter = a.x.new_zeros(N * M)
    if N == 0 or M == 0:
        return inter.reshape(N, M)
    rows = max(1, _PRECHECK_PAIRS // M)
    flat_idx, values = [], []
    for r0 in range(0, N, rows):
        ii, jj = torch.nonzero(
            _aabb_overlap(a, b, slice(r0, r0 + rows), slice(None), outer=True), as_tuple=True
        )
        ii = ii + r0
        flat_idx.append(ii * M + jj)
        values.append(_chunked_intersection(a, b, ii, jj, chunk_pairs))
    return inter.scatter(0, torch.cat(flat_idx), torch.cat(values)).reshape(N, M)


def bev_intersection_area(
    boxes_a: Tensor, boxes_b: Tensor, *, chunk_pairs: int = DEFAULT_CHUNK_PAIRS
) -> Tensor:
    """Exact BEV footprint intersection areas (m^2) of all pairs.

    Args:
        boxes_a: (N, >=7) boxes, ``(x, y, z, l, w, h, yaw, ...)``, any common frame.
        boxes_b: (M, >=7) boxes in the same frame, dtype and device.
        chunk_pairs: overlapping pairs clipped at once; bounds peak memory (~1 KB per pair).

    Returns:
        (N, M) areas, in the input dtype.
    """
    dtype = _check_pair(boxes_a, boxes_b)
    _check_chunk(chunk_pairs)
    a, b = _BEV(boxes_a, dtype), _BEV(boxes_b, dtype)
    inter = _intersection_matrix(a, b, chunk_pairs)
    return _nan_where_not(a.finite[:, None] & b.finite[None, :], inter).to(boxes_a.dtype)


def _iou_from_inter(inter: Tensor, union: Tensor) -> Tensor:
    # Two empty footprints have union 0 and intersection 0: define their IoU as 0.
    return inter / union.clamp(min=torch.finfo(union.dtype).tiny)


def _nan_where_not(finite: Tensor, values: Tensor) -> Tensor:
    # The pre-check would silently call a NaN box "far from everything" (IoU 0); make it visible.
    return torch.where(finite, values, torch.full_like(values, float("nan")))


def rotated_iou_bev(boxes_a: Tensor, boxes_b: Tensor, *, chunk_pairs: int = DEFAULT_CHUNK_PAIRS) -> Tensor:
    """Exact IoU of the BEV footprints (rotated rectangles) of all pairs.

    Args:
        boxes_a: (N, >=7) boxes ``(x, y, z, l, w, h, yaw, ...)`` (columns 0, 1, 3, 4, 6 used).
        boxes_b: (M, >=7) boxes in the same frame, dtype and device as ``boxes_a``.
        chunk_pairs: overlapping pairs clipped at once; bounds peak memory.

    Returns:
        (N, M) IoU in [0, 1], in the input dtype; an empty (N, M) tensor if N or M is 0.
    """
    dtype = _check_pair(boxes_a, boxes_b)
    _check_chunk(chunk_pairs)
    a, b = _BEV(boxes_a, dtype), _BEV(boxes_b, dtype)
    inter = _intersection_matrix(a, b, chunk_pairs)
    iou = _iou_from_inter(inter, a.area[:, None] + b.area[None, :] - inter)
    return _nan_where_not(a.finite[:, None] & b.finite[None, :], iou).to(boxes_a.dtype)


def rotated_iou_bev_pairwise(
    boxes_a: Tensor, boxes_b: Tensor, *, chunk_pairs: int = DEFAULT_CHUNK_PAIRS
) -> Tensor:
    """Exact BEV IoU of aligned pairs: row i of ``boxes_a`` with row i of ``boxes_b``.

    Args:
        boxes_a, boxes_b: (N, >=7) boxes ``(x, y, z, l, w, h, yaw, ...)``, same frame, dtype, device.

    Returns:
        (N,) IoU in [0, 1], in the input dtype.
    """
    dtype = _check_pair(boxes_a, boxes_b)
    _check_chunk(chunk_pairs)
    if boxes_a.shape[0] != boxes_b.shape[0]:
        raise ValueError(
            f"rotated_iou_bev_pairwise needs as many rows in boxes_a as in boxes_b, got "
            f"{boxes_a.shape[0]} and {boxes_b.shape[0]}; use rotated_iou_bev for all pairs"
        )
    a, b = _BEV(boxes_a, dtype), _BEV(boxes_b, dtype)
    idx = torch.nonzero(_aabb_overlap(a, b, slice(None), slice(None), outer=False), as_tuple=True)[0]
    values = _chunked_intersection(a, b, idx, idx, chunk_pairs)
    inter = torch.zeros(boxes_a.shape[0], dtype=dtype, device=boxes_a.device).scatter(0, idx, values)
    iou = _iou_from_inter(inter, a.area + b.area - inter)
    return _nan_where_not(a.finite & b.finite, iou).to(boxes_a.dtype)


def rotated_iou_3d(boxes_a: Tensor, boxes_b: Tensor, *, chunk_pairs: int = DEFAULT_CHUNK_PAIRS) -> Tensor:
    """Exact 3-D IoU of yaw-rotated boxes (all pairs).

    The intersection is the BEV intersection area times the overlap of the vertical extents
    ``[z - h/2, z + h/2]`` (z is the gravity centre); the union is ``V_a + V_b - intersection``.

    Args:
        boxes_a: (N, >=7) boxes ``(x, y, z, l, w, h, yaw, ...)``.
        boxes_b: (M, >=7) boxes in the same frame, dtype and device.

    Returns:
        (N, M) IoU in [0, 1], in the input dtype.
    """
    dtype = _check_pair(boxes_a, boxes_b)
    _check_chunk(chunk_pairs)
    a, b = _BEV(boxes_a, dtype), _BEV(boxes_b, dtype)
    inter_bev = _intersection_matrix(a, b, chunk_pairs)
    za, ha = boxes_a[:, 2].to(dtype), boxes_a[:, 5].to(dtype).clamp(min=0)
    zb, hb = boxes_b[:, 2].to(dtype), boxes_b[:, 5].to(dtype).clamp(min=0)
    top = torch.minimum((za + ha / 2)[:, None], (zb + hb / 2)[None, :])
    bottom = torch.maximum((za - ha / 2)[:, None], (zb - hb / 2)[None, :])
    inter = inter_bev * (top - bottom).clamp(min=0)
    vol_a, vol_b = a.area * ha, b.area * hb
    iou = _iou_from_inter(inter, vol_a[:, None] + vol_b[None, :] - inter)
    finite_a = a.finite & torch.isfinite(za) & torch.isfinite(ha)
    finite_b = b.finite & torch.isfinite(zb) & torch.isfinite(hb)
    return _nan_where_not(finite_a[:, None] & finite_b[None, :], iou).to(boxes_a.dtype)
