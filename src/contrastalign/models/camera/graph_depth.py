"""GraphBEV's LocalAlign (``view_transform=graph_lss``): DepthLSS whose depth branch also sees,
at each projected LiDAR point's pixel, the depths of its K nearest projected neighbours.

Calibration errors move a LiDAR point's projection off the pixel it belongs to; the depths of
its image-plane neighbours tell the depth net what depths are plausible around that pixel
(GraphBEV, Sec. 3.2, "neighbour-aware depth features via graph matching").

Depth inputs, per camera, at image resolution (B*6, 1 + K, H_img, W_img):
- points: ``batch.points`` (``points_mask``) projected with the calibration the model is given
  (``lss.project_points``; a corrupted ``cam2lidar`` moves them, which is the point). A point
  takes part when it is in front of the camera and its nearest pixel (``round(u'), round(v')``)
  lies inside the image.
- pixel owner: where several points share a pixel, the nearest (smallest depth) owns it, ties
  to the lower point index; channel 0 is its depth, exactly DepthLSS's sparse depth image.
- channels 1..K: the owner's K nearest *other* points of the same camera, by squared distance
  between continuous augmented pixel coordinates (float32 ``du*du + dv*dv``), ties to the lower
  point index, nearest first. Where the camera has fewer than K other points, the missing
  channels are 0, which DepthLSS already reads as "no LiDAR here".
- 0 at pixels no point owns.

Dual depth encoding (GraphBEV): channel 0 and channels 1..K each go through their own
1x1 conv-BN-ReLU (1 -> c1, K -> c1), are concatenated (2 c1), then BEVFusion's strided convs
(5x5 stride-4 -> c2, 5x5 stride-2 -> c3; ``dtransform_strides``). ``depthnet`` and the splat
are DepthLSS's.

Neighbour search (``image_knn``): exact, per camera, two interchangeable backends that return
the same neighbours. ``brute``: chunked all-pairs distances and a ``topk`` over int64 keys
``(float bits of d2) << 32 | index`` (the bit pattern of a non-negative float orders like the
float, so the key orders by distance, then index, with no ties), for any device. ``kdtree``:
scipy's cKDTree proposes ``K + 1 + margin`` candidates in float64, which are re-ranked with the
same float32 keys; a query whose candidate list might miss a tied or nearly tied point is
recomputed by brute force. ``auto`` uses the tree for CPU tensors (brute force over ~5k
points per camera costs seconds there) and brute force on GPUs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from contrastalign.config.choices import KnnBackend
from contrastalign.data.collate import Batch
from contrastalign.models.camera.depth_lss import (
    DepthLSSTransform,
    _conv_bn_relu,
    dtransform_strides,
    image_pixel_index,
)
from contrastalign.models.camera.lss import project_batch_points

__all__ = [
    "GraphDepthLSSTransform",
    "DualDepthTransform",
    "image_knn",
    "pixel_owners",
    "neighbour_depth_image",
    "KNN_BACKENDS",
]

KNN_BACKENDS = ("auto", "kdtree", "brute")
# Extra cKDTree candidates beyond K + 1 (self): room for float32/float64 reordering of near ties.
_KDTREE_MARGIN = 4
# cKDTree distances are float64 from the same float32 pixels; the float32 d2 is within ~3e-7
# relative of them, so a K-th float32 d2 this far below the last candidate's cannot be beaten
# by a point the tree did not return.
_KDTREE_SAFETY = 1e-6


def _keys(d2: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """int64 keys ordering (d2, index) lexicographically; d2 float32 >= 0, index < 2**31."""
    return (d2.contiguous().view(torch.int32).to(torch.int64) << 32) | index


def _sq_dist(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """(Q, 2), (Q, R, 2) or (R, 2) float32 -> (Q, R) float32 ``du*du + dv*dv``.

    Both backends rank with exactly this expression, so they agree bit for bit.
    """
    p = p if p.ndim == 3 else p.unsqueeze(0)
    du = q[:, None, 0] - p[..., 0]
    dv = q[:, None, 1] - p[..., 1]
    return du * du + dv * dv


def _knn_brute(pts: torch.Tensor, qloc: torch.Tensor, k: int, chunk_elements: int) -> torch.Tensor:
    """(n, 2) float32 points, (nq,) query positions in ``pts`` -> (nq, min(k, n-1)) neighbours."""
    n = pts.shape[0]
    kk = min(k, n - 1)
    index = torch.arange(n, device=pts.device)
    rows = max(1, chunk_elements // max(n, 1))
    out = []
    for s in range(0, qloc.numel(), rows):
        ql = qloc[s : s + rows]
        d2 = _sq_dist(pts[ql], pts)
        # A point is not its own neighbour; +inf sorts after every finite distance.
        d2[torch.arange(ql.numel(), device=pts.device), ql] = float("inf")
        top = _keys(d2, index).topk(kk, dim=1, largest=False, sorted=True).values
        out.append(top & 0xFFFFFFFF)
    return torch.cat(out) if out else torch.zeros(0, kk, dtype=torch.int64, device=pts.device)


def _knn_kdtree(pts: torch.Tensor, qloc: torch.Tensor, k: int, chunk_elements: int) -> torch.Tensor:
    """As ``_knn_brute`` (identical result), with cKDTree candidates; CPU work."""
    from scipy.spatial import cKDTree

    n = pts.shape[0]
    kk = min(k, n - 1)
    m = min(n, kk + 1 + _KDTREE_MARGIN)
    p64 = pts.detach().cpu().numpy().astype(np.float64)
    q_np = qloc.cpu().numpy()
    dist, cand = cKDTree(p64).query(p64[q_np], k=m)
    dist, cand = dist.reshape(len(q_np), m), cand.reshape(len(q_np), m)
    cand_t = torch.from_numpy(cand.astype(np.int64)).to(pts.device)
    d2 = _sq_dist(pts[qloc], pts[cand_t])
    d2 = torch.where(cand_t == qloc[:, None], torch.full_like(d2, float("inf")), d2)
    top = _keys(d2, cand_t).topk(kk, dim=1, largest=False, sorted=True).values
    nb = top & 0xFFFFFFFF
    if m < n:
        # Unreturned points lie at least as far as the last candidate (float64); re-check queries
        # whose K-th neighbour is not clearly nearer than that.
        kth_d2 = (top[:, -1] >> 32).to(torch.int32).view(torch.float32).double().cpu().numpy()
        last_d2 = dist[:, -1] ** 2
        unsure = np.nonzero(~(kth_d2 < last_d2 * (1.0 - _KDTREE_SAFETY)))[0]
        if unsure.size:
            sel = torch.from_numpy(unsure).to(pts.device)
            nb[sel] = _knn_brute(pts, qloc[sel], k, chunk_elements)
    return nb


def image_knn(
    uv: torch.Tensor,
    valid: torch.Tensor,
    k: int,
    query: torch.Tensor | None = None,
    backend: str = "auto",
    chunk_elements: int = 1 << 22,
) -> torch.Tensor:
    """K nearest neighbours in the image plane, independently per camera.

    Args:
        uv: (M, P, 2) pixel coordinates (u right, v down) of P points in each of M images.
        valid: (M, P) bool, the points that exist in each image (candidates and queries).
        k: neighbours per query.
        query: (M, P) bool subset of ``valid`` whose neighbours are wanted; default ``valid``.
        backend: ``auto`` | ``kdtree`` | ``brute`` (same result; see the module docstring).
        chunk_elements: brute force works on at most this many distances at a time (memory).

    Returns:
        (M, P, k) int64 indices into P of each query point's k nearest other valid points of
        the same image, by float32 squared distance then index, nearest first; -1 where the
        image has fewer than k other valid points, and everywhere for non-query points.
    """
    if backend not in KNN_BACKENDS:
        raise ValueError(
            f"view_transform.knn_backend={backend!r} is not a backend; choose one of {list(KNN_BACKENDS)}"
        )
    if k < 1:
        raise ValueError(f"image_knn needs k >= 1, got {k}")
    M, P = valid.shape
    query = valid if query is None else query & valid
    out = torch.full((M, P, k), -1, dtype=torch.int64, device=uv.device)
    use_tree = backend == "kdtree" or (backend == "auto" and uv.device.type == "cpu")
    search = _knn_kdtree if use_tree else _knn_brute
    # Position of each valid point among its image's valid points.
    position = valid.long().cumsum(1) - 1
    with torch.no_grad():
        for m in range(M):
            members = valid[m].nonzero().squeeze(1)
            queries = query[m].nonzero().squeeze(1)
            if members.numel() < 2 or queries.numel() == 0:
                continue
            pts = uv[m, members].float()
            nb = search(pts, position[m, queries], k, chunk_elements)
            out[m, queries, : nb.shape[1]] = members[nb]
    return out


def pixel_owners(
    col: torch.Tensor, row: torch.Tensor, depth: torch.Tensor, keep: torch.Tensor, image_hw: tuple[int, int]
) -> torch.Tensor:
    """(M, P) bool: the point that owns its pixel, the nearest (smallest depth), ties to the lower index.

    Args: col, row (M, P) int64 pixel; depth (M, P); keep (M, P) bool points on the image.
    """
    M, P = depth.shape
    H, W = image_hw
    cam = torch.arange(M, device=depth.device)[:, None].expand(M, P)
    flat = (cam * H + row.clamp(0, H - 1)) * W + col.clamp(0, W - 1)
    nearest = torch.full((M * H * W,), float("inf"), dtype=depth.dtype, device=depth.device)
    nearest = nearest.scatter_reduce(0, flat[keep], depth[keep], reduce="amin", include_self=True)
    tied = keep & (depth == nearest[flat])
    index = torch.arange(P, device=depth.device)[None].expand(M, P)
    first = torch.full((M * H * W,), P, dtype=torch.int64, device=depth.device)
    first = first.scatter_reduce(0, flat[tied], index[tied], reduce="amin", include_self=True)
    return tied & (index == first[flat])


def neighbour_depth_image(
    uv: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    image_hw: tuple[int, int],
    k: int,
    backend: str = "auto",
) -> torch.Tensor:
    """Rasterise projected points and their K nearest projected neighbours' depths.

    Args:
        uv: (B, N, P, 2) augmented pixels; depth: (B, N, P) camera z in metres;
        valid: (B, N, P) bool (in front of the camera and a real point).
        image_hw: (H, W) of the augmented images. k: neighbours.

    Returns:
        (B*N, 1 + k, H, W): channel 0 the owning point's depth (DepthLSS's sparse depth image),
        channels 1..k its neighbours' depths nearest first (0 where missing); 0 off the points.
    """
    B, N, P = depth.shape
    H, W = image_hw
    M = B * N
    uv, depth, valid = uv.reshape(M, P, 2), depth.reshape(M, P), valid.reshape(M, P)
    col, row, on_image = image_pixel_index(uv, image_hw)
    keep = valid & on_image
    owner = pixel_owners(col, row, depth, keep, image_hw)
    nb = image_knn(uv, keep, k, query=owner, backend=backend)
    m_idx, p_idx = owner.nonzero(as_tuple=True)
    nbr = nb[m_idx, p_idx]  # (n_owners, k)
    nb_depth = torch.where(
        nbr >= 0, depth[m_idx[:, None], nbr.clamp(min=0)], torch.zeros_like(nbr, dtype=depth.dtype)
    )
    out = torch.zeros(M, 1 + k, H, W, dtype=depth.dtype, device=depth.device)
    out[m_idx, :, row[m_idx, p_idx], col[m_idx, p_idx]] = torch.cat([depth[m_idx, p_idx, None], nb_depth], 1)
    return out


class DualDepthTransform(nn.Module):
    """GraphBEV's dual depth encoding: (M, 1 + K, H_img, W_img) -> (M, c3, h, w).

    Channel 0 (point depth) and channels 1..K (neighbour depths) each pass a 1x1 conv-BN-ReLU to
    ``c1``; the concatenation (2 c1) passes BEVFusion's 5x5 strided convs to ``c2`` then ``c3``
    (``strides`` from ``dtransform_strides``, extra stride stages at ``c3``).
    """

    def __init__(self, k: int, channels: Sequence[int], strides: Sequence[int]):
        super().__init__()
        c1, c2, c3 = (int(c) for c in channels)
        self.k = int(k)
        self.point = nn.Sequential(*_conv_bn_relu(1, c1, 1))
        self.neighbours = nn.Sequential(*_conv_bn_relu(self.k, c1, 1))
        layers = _conv_bn_relu(2 * c1, c2, 5, strides[0])
        layers += _conv_bn_relu(c2, c3, 5, strides[1])
        for s in strides[2:]:
            layers += _conv_bn_relu(c3, c3, 5, s)
        self.trunk = nn.Sequential(*layers)

    def forward(self, d: torch.Tensor) -> torch.Tensor:
        return self.trunk(torch.cat([self.point(d[:, :1]), self.neighbours(d[:, 1:])], 1))


class GraphDepthLSSTransform(DepthLSSTransform):
    """GraphBEV LocalAlign. Input and output as ``LSSTransform``; see the module docstring.

    Args (beyond ``LSSTransform``'s, which ``**kwargs`` passes on):
        num_neighbours: K nearest projected LiDAR neighbours of each point in the image plane
            (GraphBEV's released bevfusion_graph config: K_graph = 8). Not ContrastAlign's ``k``.
        dtransform_channels: (c1, c2, c3): each 1x1 branch -> c1, strided convs -> c2 -> c3
            (GraphBEV: 8 per branch, 32, 64).
        depthnet_channels: width of ``depthnet``'s 3x3 convs; None = ``in_channels``.
        knn_backend: ``auto`` | ``kdtree`` | ``brute`` (identical neighbours; speed only).
    """

    def __init__(
        self,
        in_channels: int,
        num_neighbours: int = 8,
        dtransform_channels: Sequence[int] = (8, 32, 64),
        depthnet_channels: int | None = None,
        knn_backend: KnnBackend = KnnBackend.auto,
        **kwargs,
    ) -> None:
        k = num_neighbours
        if isinstance(k, bool) or int(k) != k or int(k) < 1:
            raise ValueError(
                f"view_transform.num_neighbours must be an integer >= 1 for graph_lss, got {k!r}; "
                "for no neighbours use view_transform=depth_lss"
            )
        if knn_backend not in KNN_BACKENDS:
            raise ValueError(
                f"view_transform.knn_backend={knn_backend!r} is not a backend; choose one of {list(KNN_BACKENDS)}"
            )
        self.k = int(k)
        self.knn_backend = knn_backend
        super().__init__(
            in_channels,
            depth_in_channels=1 + self.k,
            dtransform_channels=dtransform_channels,
            depthnet_channels=depthnet_channels,
            **kwargs,
        )
        # Replaces DepthLSS's single-input branch; depthnet still sees c3 depth channels.
        self.dtransform = DualDepthTransform(
            self.k, self.dtransform_channels, dtransform_strides(self.feature_stride)
        )

    def depth_inputs(self, batch: Batch, img_hw: tuple[int, int]) -> torch.Tensor:
        """(B*6, 1 + k, H_img, W_img): point depth and its k neighbours' depths (module docstring)."""
        uv, depth, valid = project_batch_points(batch)
        return neighbour_depth_image(uv, depth, valid, img_hw, self.k, backend=self.knn_backend)
