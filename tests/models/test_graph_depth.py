"""GraphBEV LocalAlign (graph_lss): image-plane KNN, the neighbour-depth image, dual depth encoding.

References are independent of the implementation: a NumPy loop over points with a stable
``np.argsort`` of squared image distances (ties to the lower index), a per-pixel dictionary
for pixel ownership, and a hand-computed rig case.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from factories import make_sample, ring_rig
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.collate import collate
from contrastalign.models.camera.depth_lss import DepthLSSTransform
from contrastalign.models.camera.graph_depth import (
    GraphDepthLSSTransform,
    image_knn,
    neighbour_depth_image,
)
from contrastalign.models.camera.lss import project_points

H_IMG, W_IMG = 96, 160


# ---------------------------------------------------------------- references
def ref_knn(uv: np.ndarray, valid: np.ndarray, k: int) -> np.ndarray:
    """(M, P, 2), (M, P) -> (M, P, k): a loop over query points, stable argsort of float32 d2."""
    M, P = valid.shape
    out = np.full((M, P, k), -1, dtype=np.int64)
    uv = uv.astype(np.float32)
    for m in range(M):
        members = np.nonzero(valid[m])[0]
        for i in members:
            others = members[members != i]
            du = uv[m, others, 0] - uv[m, i, 0]
            dv = uv[m, others, 1] - uv[m, i, 1]
            d2 = du * du + dv * dv  # float32, as the model ranks
            order = others[np.argsort(d2, kind="stable")][:k]
            out[m, i, : len(order)] = order
    return out


def ref_depth_image(
    uv: np.ndarray, depth: np.ndarray, valid: np.ndarray, k: int, H: int, W: int
) -> np.ndarray:
    """(M, P, 2) pixels, (M, P) depths, (M, P) bool -> (M, 1 + k, H, W) by explicit loops."""
    M, P = depth.shape
    u = uv[..., 0].astype(np.float32)
    v = uv[..., 1].astype(np.float32)
    col = np.floor(u + np.float32(0.5)).astype(np.int64)
    row = np.floor(v + np.float32(0.5)).astype(np.int64)
    keep = valid & (col >= 0) & (col < W) & (row >= 0) & (row < H)
    nb = ref_knn(uv, keep, k)
    out = np.zeros((M, 1 + k, H, W))
    for m in range(M):
        owner: dict[tuple[int, int], int] = {}
        for i in np.nonzero(keep[m])[0]:
            pix = (row[m, i], col[m, i])
            j = owner.get(pix)
            if j is None or depth[m, i] < depth[m, j]:  # ascending i: equal depth keeps the lower index
                owner[pix] = i
        for (r, c), i in owner.items():
            out[m, 0, r, c] = depth[m, i]
            for slot, j in enumerate(nb[m, i]):
                out[m, 1 + slot, r, c] = depth[m, j] if j >= 0 else 0.0
    return out


def rig_batch(points: np.ndarray, augment: bool = False, seed: int = 0, focal: float | None = None):
    """A one-sample batch on the factories' 6-camera ring, optionally with image and LiDAR augmentation."""
    rng = np.random.default_rng(seed)
    s = make_sample(seed=seed, image_hw=(H_IMG, W_IMG), n_points=24, n_boxes=1)
    K, T = ring_rig((H_IMG, W_IMG), focal=focal)
    pts = np.zeros((len(points), 5), dtype=np.float32)
    pts[:, :3] = points
    changes = dict(points=pts, intrinsics=K, cam2lidar=T)
    if augment:
        a = rng.uniform(-0.7, 0.7)
        aug = np.eye(4)
        aug[:3, :3] = rng.uniform(0.9, 1.1) * np.array(
            [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
        )
        aug[:3, 3] = rng.normal(scale=0.5, size=3)
        pr = np.tile(np.eye(3), (6, 1, 1))
        pt = np.zeros((6, 3))
        for n in range(6):
            t = math.radians(rng.uniform(-5, 5))
            A = rng.uniform(0.9, 1.1) * np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
            c = np.array([W_IMG, H_IMG]) / 2
            pr[n, :2, :2] = A
            pt[n, :2] = c - A @ c + rng.uniform(-3, 3, 2)
        changes.update(lidar_aug=aug, post_rot=pr, post_trans=pt)
    return collate([dataclasses.replace(s, **changes)])


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    r, phi = rng.uniform(2, 40, n), rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-2, 2, n)], 1)


def small_graph_lss(**kw) -> GraphDepthLSSTransform:
    args = dict(
        in_channels=16,
        out_channels=8,
        image_size=(H_IMG, W_IMG),
        feature_stride=8,
        xbound=(-24.0, 24.0, 0.75),
        ybound=(-24.0, 24.0, 0.75),
        dbound=(1.0, 31.0, 1.0),
        num_neighbours=4,
    )
    args.update(kw)
    return GraphDepthLSSTransform(**args)


# ---------------------------------------------------------------- KNN against brute force
@st.composite
def knn_case(draw):
    M = draw(st.integers(1, 3))
    P = draw(st.integers(0, 40))
    k = draw(st.integers(1, 10))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        # Small integer grid: many exact ties and duplicate positions (exact in float32).
        uv = rng.integers(0, 5, size=(M, P, 2)).astype(np.float32)
    else:
        uv = rng.uniform(0, 50, size=(M, P, 2)).astype(np.float32)
    valid = rng.random((M, P)) < draw(st.sampled_from([0.0, 0.5, 1.0]))
    return uv, valid, k


@settings(max_examples=60, deadline=None)
@given(case=knn_case(), backend=st.sampled_from(["brute", "kdtree"]))
def test_image_knn_matches_brute_force_loop(case, backend):
    uv, valid, k = case
    got = image_knn(torch.from_numpy(uv), torch.from_numpy(valid), k, backend=backend)
    np.testing.assert_array_equal(got.numpy(), ref_knn(uv, valid, k))


@pytest.mark.parametrize("backend", ["brute", "kdtree"])
def test_image_knn_many_points_chunked(backend):
    """3000 points: the brute force runs in many chunks, the tree returns a partial candidate list."""
    rng = np.random.default_rng(3)
    uv = np.concatenate(
        [rng.uniform(0, 300, size=(1, 2500, 2)), rng.integers(0, 20, size=(1, 500, 2))], 1
    ).astype(np.float32)
    valid = rng.random((1, 3000)) < 0.9
    got = image_knn(torch.from_numpy(uv), torch.from_numpy(valid), 8, backend=backend, chunk_elements=50_000)
    np.testing.assert_array_equal(got.numpy(), ref_knn(uv, valid, 8))


def test_image_knn_ties_go_to_the_lower_index():
    # Query 0 at the origin; points 1..4 all at distance 1, point 5 at distance 0 (a duplicate).
    uv = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 0.0]]])
    valid = torch.ones(1, 6, dtype=torch.bool)
    for backend in ("brute", "kdtree"):
        nb = image_knn(uv, valid, 3, backend=backend)
        assert nb[0, 0].tolist() == [5, 1, 2]
        assert nb[0, 5].tolist() == [0, 1, 2]


def test_image_knn_fewer_than_k_and_empty():
    uv = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [1.0, 0.0]], [[5.0, 5.0], [0.0, 0.0], [0.0, 0.0]]])
    valid = torch.tensor([[True, True, True], [True, False, False]])
    for backend in ("brute", "kdtree"):
        nb = image_knn(uv, valid, 4, backend=backend)
        assert nb[0, 0].tolist() == [2, 1, -1, -1]
        assert nb[0, 1].tolist() == [2, 0, -1, -1]  # |(3,4)-(1,0)|^2 = 20 < 25
        assert (nb[1] == -1).all()  # a lone point has no neighbours; invalid points are not queried
        empty = image_knn(torch.zeros(2, 0, 2), torch.zeros(2, 0, dtype=torch.bool), 4, backend=backend)
        assert empty.shape == (2, 0, 4)


def test_image_knn_query_subset_and_bad_backend():
    uv = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]]])
    valid = torch.ones(1, 3, dtype=torch.bool)
    nb = image_knn(uv, valid, 1, query=torch.tensor([[False, False, True]]))
    assert nb[0, :, 0].tolist() == [-1, -1, 1]  # non-queries get nothing; candidates stay all valid points
    with pytest.raises(ValueError, match="knn_backend"):
        image_knn(uv, valid, 1, backend="faiss")


# ---------------------------------------------------------------- the neighbour-depth image
@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), augment=st.booleans(), k=st.integers(1, 6))
def test_depth_inputs_match_loop_reference(seed, augment, k):
    rng = np.random.default_rng(seed)
    pts = random_points(rng, 400)
    pts = np.concatenate([pts, pts[:60] * 1.7, pts[60:80]], 0)  # same ray (pixel), and exact duplicates
    b = rig_batch(pts, augment=augment, seed=seed)
    b.points_mask[0, rng.random(b.points_mask.shape[1]) < 0.1] = False
    got = small_graph_lss(num_neighbours=k).depth_inputs(b, (H_IMG, W_IMG))
    uv, depth, in_front = project_points(
        b.points[..., :3], b.intrinsics, b.cam2lidar, b.post_rot, b.post_trans, b.lidar_aug
    )
    valid = (in_front & b.points_mask[:, None]).flatten(0, 1).numpy()
    expect = ref_depth_image(uv.flatten(0, 1).numpy(), depth.flatten(0, 1).numpy(), valid, k, H_IMG, W_IMG)
    assert got.shape == (6, 1 + k, H_IMG, W_IMG)
    np.testing.assert_array_equal(got.numpy(), expect.astype(np.float32))
    # Channel 0 is DepthLSS's sparse depth image.
    dlss = DepthLSSTransform(
        16,
        out_channels=8,
        image_size=(H_IMG, W_IMG),
        feature_stride=8,
        xbound=(-24, 24, 0.75),
        ybound=(-24, 24, 0.75),
        dbound=(1, 31, 1),
    )
    torch.testing.assert_close(got[:, :1], dlss.depth_inputs(b, (H_IMG, W_IMG)))


def test_depth_image_hand_case():
    """Ring rig, focal 100, 160 x 96 images: CAM_FRONT (camera 0) looks along +x from (0.5, 0, 1.6),
    so a point (x, y, 1.6) is at depth x - 0.5, u = 80 - 100 y / (x - 0.5), v = 48."""
    pts = np.array(
        [
            [10.5, 0.00, 1.6],  # P0: depth 10, u = 80     -> pixel (48, 80)
            [10.5, -0.33, 1.6],  # P1: depth 10, u = 83.3  -> (48, 83)
            [10.5, 0.66, 1.6],  # P2: depth 10, u = 73.4   -> (48, 73)
            [20.5, 0.05, 1.6],  # P3: depth 20, u = 79.75  -> (48, 80), behind P0 in the same pixel
            [-10.0, 0.0, 1.6],  # behind CAM_FRONT
            [10.5, 10.0, 1.6],  # u = -20: left of the image
            [10.5, 0.10, 1.6],  # masked out
        ]
    )
    b = rig_batch(pts, focal=100.0)
    b.points_mask[0, 6] = False
    img = small_graph_lss(num_neighbours=4).depth_inputs(b, (H_IMG, W_IMG))[0]
    # Image distances: P0-P3 0.25, P0-P1 3.3, P1-P3 3.55, P2-P3 6.35, P0-P2 6.6, P1-P2 9.9.
    # Each pixel: own depth, then the neighbours' depths nearest first; only 3 others exist, so slot 4 is 0.
    expect = {(48, 80): [10, 20, 10, 10, 0], (48, 83): [10, 10, 20, 10, 0], (48, 73): [10, 20, 10, 10, 0]}
    for (r, c), values in expect.items():
        np.testing.assert_allclose(img[:, r, c].numpy(), values, rtol=1e-5)
    assert torch.count_nonzero(img[0]).item() == 3
    assert torch.count_nonzero(img).item() == 3 * 4


def test_empty_cloud_and_points_off_the_images_give_zero_inputs():
    vt = small_graph_lss(num_neighbours=3)
    assert not vt.depth_inputs(rig_batch(np.zeros((0, 3))), (H_IMG, W_IMG)).any()
    # Straight up and straight down: in front of no camera's image.
    up = rig_batch(np.array([[0.0, 0.0, 30.0], [0.1, 0.0, -30.0], [0.0, 0.0, 0.0]]))
    assert not vt.depth_inputs(up, (H_IMG, W_IMG)).any()


def test_neighbour_depth_image_on_plain_tensors():
    """Two cameras, three points: one camera sees all, the other sees one (no neighbours)."""
    uv = torch.tensor([[[[2.0, 1.0], [4.0, 1.0], [2.2, 1.4]], [[0.0, 0.0], [9.0, 9.0], [1.0, 2.0]]]])
    depth = torch.tensor([[[5.0, 6.0, 7.0], [3.0, 4.0, 8.0]]])
    valid = torch.tensor([[[True, True, True], [True, True, False]]])
    img = neighbour_depth_image(uv, depth, valid, (4, 6), k=2)
    assert img.shape == (2, 3, 4, 6)
    # Camera 0: point 2 rounds to pixel (1, 2) with point 0; point 0 is nearer (5 m) and owns it.
    assert img[0, :, 1, 2].tolist() == [5.0, 7.0, 6.0]
    assert img[0, :, 1, 4].tolist() == [6.0, 7.0, 5.0]  # |(4,1)-(2.2,1.4)| < |(4,1)-(2,1)|
    assert torch.count_nonzero(img[0]).item() == 6
    # Camera 1: (9, 9) is off the 4 x 6 image, so (0, 0) has no neighbour.
    assert img[1, :, 0, 0].tolist() == [3.0, 0.0, 0.0] and torch.count_nonzero(img[1]).item() == 1


# ---------------------------------------------------------------- dual depth encoding
def test_dual_encoding_layout_matches_graphbev():
    vt = small_graph_lss(num_neighbours=8)
    enc = vt.dtransform
    shape = lambda seq: [  # noqa: E731
        (c.in_channels, c.out_channels, c.kernel_size[0], c.stride[0])
        for c in seq
        if isinstance(c, torch.nn.Conv2d)
    ]
    assert shape(enc.point) == [(1, 8, 1, 1)]
    assert shape(enc.neighbours) == [(8, 8, 1, 1)]
    assert shape(enc.trunk) == [(16, 32, 5, 4), (32, 64, 5, 2)]
    assert vt.depth_in_channels == 9
    assert [m.in_channels for m in vt.depthnet if isinstance(m, torch.nn.Conv2d)][0] == 16 + 64


def test_neighbour_channels_reach_the_depth_net():
    """The released code dropped the neighbours ([:, :1]); here changing only them changes the output."""
    vt = small_graph_lss(num_neighbours=4).eval()
    d = torch.zeros(6, 5, H_IMG, W_IMG)
    d[:, 0, 40, 50] = 10.0
    d2 = d.clone()
    d2[:, 1:, 40, 50] = torch.tensor([11.0, 12.0, 9.0, 8.0])
    with torch.no_grad():
        assert not torch.allclose(vt.dtransform(d), vt.dtransform(d2))


def test_forward_shapes_and_depth_loss():
    vt = small_graph_lss(num_neighbours=4, depth_loss_weight=1.0).train()
    b = rig_batch(random_points(np.random.default_rng(0), 2000), augment=True)
    out = vt(torch.randn(1, 6, 16, 12, 20), b)
    assert out.bev.shape == (1, 8, 64, 64) and out.depth.shape == (1, 6, 30, 12, 20)
    assert torch.isfinite(out.losses["loss_depth"]) and out.losses["loss_depth"].item() > 0


@pytest.mark.parametrize("stride", [4, 16])
def test_other_feature_strides(stride):
    vt = small_graph_lss(feature_stride=stride).eval()
    b = rig_batch(random_points(np.random.default_rng(1), 500))
    h, w = math.ceil(H_IMG / stride), math.ceil(W_IMG / stride)
    with torch.no_grad():
        out = vt(torch.randn(1, 6, 16, h, w), b)
    assert out.depth.shape[-2:] == (h, w) and torch.isfinite(out.bev).all()


def test_bad_arguments_fail_clearly():
    with pytest.raises(ValueError, match="view_transform.num_neighbours"):
        small_graph_lss(num_neighbours=0)
    with pytest.raises(ValueError, match="knn_backend"):
        small_graph_lss(knn_backend="ball")
    # The neighbour count is not the top-level knob k (ContrastAlign's K): no knob is read.
    assert getattr(GraphDepthLSSTransform, "KNOBS", ()) == ()
