"""BEV pooling: every implementation against a plain Python loop; the calibration cache."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.collate import Batch
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.camera.bev_pool import (
    POOL_IMPLS,
    PlanCache,
    PoolIndex,
    bev_pool,
    bev_splat,
    metric_to_coords,
)
from contrastalign.models.camera.lss import BEV_POOL_CHOICES, LSSTransform

IMPLS = sorted(POOL_IMPLS)


def loop_pool(feats: np.ndarray, coords: np.ndarray, B: int, Z: int, H: int, W: int) -> np.ndarray:
    """The definition: add each in-range point's features to its voxel, z-major channels."""
    C = feats.shape[1]
    out = np.zeros((B, Z * C, H, W), dtype=np.float64)
    for p in range(len(feats)):
        b, z, y, x = (int(v) for v in coords[p])
        if 0 <= b < B and 0 <= z < Z and 0 <= y < H and 0 <= x < W:
            out[b, z * C : (z + 1) * C, y, x] += feats[p]
    return out


def random_case(seed: int, P: int, C: int, B: int, Z: int, H: int, W: int):
    rng = np.random.default_rng(seed)
    # Indices reach 2 beyond each side, so some points are out of range; small grids force duplicates.
    coords = np.stack([rng.integers(-2, d + 2, size=P) for d in (B, Z, H, W)], 1).astype(np.int64)
    feats = rng.normal(size=(P, C)).astype(np.float32)
    return feats, coords


dims = st.tuples(
    st.integers(0, 300),  # P
    st.integers(1, 5),  # C
    st.integers(1, 3),  # B
    st.integers(1, 3),  # Z
    st.integers(1, 7),  # H
    st.integers(1, 7),  # W
)


@pytest.mark.parametrize("impl", IMPLS)
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), d=dims)
def test_pool_matches_loop(impl, seed, d):
    P, C, B, Z, H, W = d
    feats, coords = random_case(seed, P, C, B, Z, H, W)
    out = bev_pool(torch.from_numpy(feats), torch.from_numpy(coords), B, Z, H, W, impl=impl)
    assert out.shape == (B, Z * C, H, W)
    np.testing.assert_allclose(
        out.double().numpy(), loop_pool(feats, coords, B, Z, H, W), rtol=1e-5, atol=1e-5
    )


@pytest.mark.parametrize("impl", IMPLS)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), d=dims)
def test_pool_gradient_matches_loop(impl, seed, d):
    """d/dfeats of sum(G * pool(feats)) is G at each kept point's voxel, 0 for dropped points."""
    P, C, B, Z, H, W = d
    feats, coords = random_case(seed, P, C, B, Z, H, W)
    G = np.random.default_rng(seed + 1).normal(size=(B, Z * C, H, W))
    f = torch.from_numpy(feats).double().requires_grad_()
    out = bev_pool(f, torch.from_numpy(coords), B, Z, H, W, impl=impl)
    (out * torch.from_numpy(G)).sum().backward()
    expect = np.zeros((P, C))
    for p in range(P):
        b, z, y, x = coords[p]
        if 0 <= b < B and 0 <= z < Z and 0 <= y < H and 0 <= x < W:
            expect[p] = G[b, z * C : (z + 1) * C, y, x]
    np.testing.assert_allclose(f.grad.numpy(), expect, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("impl", IMPLS)
def test_empty_input_gives_zeros_and_a_gradient(impl):
    f = torch.zeros(0, 4, requires_grad=True)
    out = bev_pool(f, torch.zeros(0, 4, dtype=torch.long), 2, 1, 3, 5, impl=impl)
    assert out.shape == (2, 4, 3, 5) and not out.any()
    out.sum().backward()
    assert f.grad is not None and f.grad.shape == (0, 4)


@pytest.mark.parametrize("impl", IMPLS)
def test_all_points_out_of_range(impl):
    coords = torch.tensor([[0, 0, -1, 0], [0, 1, 0, 0], [3, 0, 0, 0], [0, 0, 0, 9]])
    out = bev_pool(torch.ones(4, 2), coords, 1, 1, 2, 2, impl=impl)
    assert not out.any()


@pytest.mark.parametrize("impl", IMPLS)
def test_half_precision_accumulates_in_float32(impl):
    # 3000 copies of 1.0 into one voxel: float16 accumulation would stop near 2048.
    coords = torch.zeros(3000, 4, dtype=torch.long)
    out = bev_pool(torch.ones(3000, 1, dtype=torch.float16), coords, 1, 1, 1, 1, impl=impl)
    assert out.dtype == torch.float32 and out.item() == 3000.0


def test_pool_index_plans_agree():
    """Mostly-kept coordinates use the trash-row plan, mostly-dropped ones the gather plan."""
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(500, 3)).astype(np.float32)
    inside = np.stack(
        [np.zeros(500), rng.integers(0, 2, 500), rng.integers(0, 4, 500), rng.integers(0, 4, 500)], 1
    )
    outside = inside.copy()
    outside[100:, 2] = 99  # 80 % dropped
    for coords, gathers in ((inside, False), (outside, True)):
        c = torch.from_numpy(coords.astype(np.int64))
        index = PoolIndex.from_coords(c, 1, 2, 4, 4)
        assert (index.gather is not None) == gathers
        np.testing.assert_allclose(
            index.pool(torch.from_numpy(feats)).numpy(),
            loop_pool(feats, coords, 1, 2, 4, 4),
            rtol=1e-5,
            atol=1e-5,
        )


def test_pool_index_rejects_wrong_row_count():
    index = PoolIndex.from_coords(torch.zeros(5, 4, dtype=torch.long), 1, 1, 1, 1)
    with pytest.raises(ValueError, match=r"\(5, C\)"):
        index.pool(torch.ones(4, 2))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown bev_pool implementation 'quick'"):
        bev_pool(torch.ones(1, 1), torch.zeros(1, 4, dtype=torch.long), 1, 1, 1, 1, impl="quick")
    with pytest.raises(ValueError, match="coords must be"):
        bev_pool(torch.ones(2, 1), torch.zeros(2, 3, dtype=torch.long), 1, 1, 1, 1)
    with pytest.raises(ValueError, match="integer"):
        bev_pool(torch.ones(2, 1), torch.zeros(2, 4), 1, 1, 1, 1)


# ---------------------------------------------------------------- fused depth x context splat
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), d=dims, n_pix=st.integers(1, 20))
def test_fused_splat_matches_loop_with_gradients(seed, d, n_pix):
    P, C, B, Z, H, W = d
    rng = np.random.default_rng(seed)
    _, coords = random_case(seed, P, C, B, Z, H, W)
    depth = rng.random(P)
    context = rng.normal(size=(n_pix, C))
    pixel = rng.integers(0, n_pix, P)
    G = rng.normal(size=(B, Z * C, H, W))
    dt = torch.from_numpy(depth).requires_grad_()
    ct = torch.from_numpy(context).requires_grad_()
    out = bev_splat(dt, ct, torch.from_numpy(pixel), torch.from_numpy(coords), B, Z, H, W)
    np.testing.assert_allclose(
        out.detach().numpy(),
        loop_pool(depth[:, None] * context[pixel], coords, B, Z, H, W),
        rtol=1e-9,
        atol=1e-9,
    )
    (out * torch.from_numpy(G)).sum().backward()
    g_depth, g_context = np.zeros(P), np.zeros((n_pix, C))
    for p in range(P):
        b, z, y, x = coords[p]
        if 0 <= b < B and 0 <= z < Z and 0 <= y < H and 0 <= x < W:
            g = G[b, z * C : (z + 1) * C, y, x]
            g_depth[p] = g @ context[pixel[p]]
            g_context[pixel[p]] += depth[p] * g
    np.testing.assert_allclose(dt.grad.numpy(), g_depth, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ct.grad.numpy(), g_context, rtol=1e-9, atol=1e-9)


def test_fused_splat_rejects_bad_shapes():
    coords = torch.zeros(3, 4, dtype=torch.long)
    with pytest.raises(ValueError, match=r"pixel indices must lie in \[0, 2\)"):
        bev_splat(torch.ones(3), torch.ones(2, 1), torch.tensor([0, 1, 2]), coords, 1, 1, 1, 1)
    with pytest.raises(ValueError, match=r"depth must be \(3,\)"):
        bev_splat(torch.ones(4), torch.ones(2, 1), torch.tensor([0, 1, 1]), coords, 1, 1, 1, 1)


def test_metric_to_coords_floors_and_drops():
    grid = BEVGrid((-2.0, 2.0, 1.0), (0.0, 3.0, 0.5), (-1.0, 1.0, 1.0))
    pts = torch.tensor(
        [
            [-2.0, 0.0, -1.0],  # the lower corner: voxel (z 0, y 0, x 0)
            [1.999, 2.999, 0.999],  # just inside the upper corner: (1, 5, 3)
            [-2.001, 1.0, 0.0],  # just below x_min: x index -1 (a truncating cast would give 0)
            [2.0, 1.0, 0.0],  # x_max is exclusive: x index 4 = W
            [0.2, 1.26, -0.5],  # (0, 2, 2)
            [float("nan"), 1.0, 0.0],  # non-finite: dropped
        ]
    ).view(1, -1, 3)
    c = metric_to_coords(pts, grid)
    assert c[:, 0].tolist() == [0] * 6
    assert c[0, 1:].tolist() == [0, 0, 0]
    assert c[1, 1:].tolist() == [1, 5, 3]
    assert c[2, 3].item() == -1
    assert c[3, 3].item() == 4
    assert c[4, 1:].tolist() == [0, 2, 2]
    out = bev_pool(torch.ones(6, 1), c, 1, grid.Z, grid.H, grid.W)
    assert out.sum().item() == 3.0  # rows 0, 1 and 4 are in range


def test_cache_hits_on_equal_values_and_misses_on_any_change():
    cache = PlanCache()
    built = []

    def build():
        built.append(1)
        return PoolIndex.from_coords(torch.zeros(1, 4, dtype=torch.long), 1, 1, 1, 1)

    a = torch.eye(3)
    cache.get((a, (4, 4)), build)
    cache.get((a.clone(), (4, 4)), build)  # equal values, another tensor: hit
    assert (cache.hits, cache.misses) == (1, 1)
    a[0, 1] = 1e-6  # an in-place edit of the caller's tensor must not leak into the cache
    cache.get((a, (4, 4)), build)
    cache.get((a, (4, 5)), build)
    cache.get((torch.eye(4), (4, 5)), build)  # another shape
    assert (cache.hits, cache.misses) == (1, 4) and len(built) == 4


# ---------------------------------------------------------------- the cached path in LSS
def _batch(B: int = 1, H: int = 32, W: int = 88) -> Batch:
    """Six outward-looking cameras, 1.6 m high, on a 6-camera ring like nuScenes'."""
    yaws = [0.0, -55.0, 55.0, 180.0, 110.0, -110.0]
    c2l = torch.zeros(B, 6, 4, 4)
    K = torch.zeros(B, 6, 3, 3)
    for i, a in enumerate(map(math.radians, yaws)):
        x = torch.tensor([math.sin(a), -math.cos(a), 0.0])
        z = torch.tensor([math.cos(a), math.sin(a), 0.0])
        c2l[:, i, :3, :3] = torch.stack([x, torch.tensor([0.0, 0.0, -1.0]), z], 1)
        c2l[:, i, :3, 3] = torch.tensor([0.5, 0.0, 1.6])
        c2l[:, i, 3, 3] = 1.0
        K[:, i] = torch.tensor([[0.8 * W, 0.0, W / 2], [0.0, 0.8 * W, H / 2], [0.0, 0.0, 1.0]])
    return Batch(
        points=torch.zeros(B, 1, 5),
        points_mask=torch.zeros(B, 1, dtype=torch.bool),
        images=torch.zeros(B, 6, 3, H, W),
        intrinsics=K,
        cam2lidar=c2l,
        post_rot=torch.eye(3).repeat(B, 6, 1, 1),
        post_trans=torch.zeros(B, 6, 3),
        lidar_aug=torch.eye(4).repeat(B, 1, 1),
        image_valid=torch.ones(B, 6, dtype=torch.bool),
        gt_boxes=[],
        gt_labels=[],
    )


def _lss(impl: str) -> LSSTransform:
    torch.manual_seed(0)
    return LSSTransform(
        in_channels=8,
        out_channels=4,
        image_size=(32, 88),
        feature_stride=8,
        xbound=(-20.0, 20.0, 1.0),
        ybound=(-20.0, 20.0, 1.0),
        zbound=(-5.0, 5.0, 5.0),
        dbound=(1.0, 30.0, 2.0),
        bev_pool=impl,
    ).eval()


# A change of each calibration field big enough to move frustum points across 1 m cells.
_CHANGES = {
    "intrinsics": ((0, 0, 0, 2), 3.0),  # cx, pixels
    "cam2lidar": ((0, 0, 0, 3), 0.5),  # x translation, metres
    "post_rot": ((0, 0, 0, 0), 0.1),  # horizontal scale
    "post_trans": ((0, 0, 0), 3.0),  # horizontal shift, pixels
    "lidar_aug": ((0, 0, 3), 0.5),  # x translation, metres
}


def _changed(batch: Batch, field: str) -> Batch:
    import dataclasses

    v = getattr(batch, field).clone()
    idx, delta = _CHANGES[field]
    v[idx] += delta
    return dataclasses.replace(batch, **{field: v})


@pytest.mark.parametrize("field", ["intrinsics", "cam2lidar", "post_rot", "post_trans", "lidar_aug"])
@pytest.mark.parametrize("impl", ["fast", "fused"])
def test_lss_cache_reuses_and_recomputes_on_calibration_change(field, impl):
    fast, naive = _lss(impl), _lss("naive")
    naive.load_state_dict(fast.state_dict())
    feats = torch.randn(1, 6, 8, 4, 11)
    b0 = _batch()
    with torch.no_grad():
        fast(feats, b0)
        out_same = fast(feats, _batch())  # equal calibration in new tensors: cache hit
        assert (fast._pool_cache.hits, fast._pool_cache.misses) == (1, 1)
        torch.testing.assert_close(out_same.bev, naive(feats, b0).bev, rtol=1e-5, atol=1e-5)
        b1 = _changed(b0, field)
        out_new = fast(feats, b1)
        assert fast._pool_cache.misses == 2
        ref = naive(feats, b1).bev
        torch.testing.assert_close(out_new.bev, ref, rtol=1e-5, atol=1e-5)
        # The change must matter, or this test would not show a recomputation.
        assert not torch.allclose(out_same.bev, ref, rtol=1e-5, atol=1e-5)


def test_lss_gradients_agree_across_implementations():
    b = _batch(B=2)
    grads = {}
    for impl in BEV_POOL_CHOICES:
        vt = _lss(impl).train()
        feats = torch.randn(2, 6, 8, 4, 11, generator=torch.Generator().manual_seed(0), requires_grad=True)
        vt(feats, b).bev.square().sum().backward()
        grads[impl] = (feats.grad, vt.depthnet.weight.grad)
    for impl in BEV_POOL_CHOICES:
        for a, r in zip(grads[impl], grads["naive"]):
            # sort_interval differences float32 prefix sums: errors scale with the running total.
            torch.testing.assert_close(a, r, rtol=1e-4, atol=5e-5 * r.abs().max().item())


def test_lss_implementations_agree():
    feats = torch.randn(2, 6, 8, 4, 11)
    b = _batch(B=2)
    b.lidar_aug[1] = torch.tensor(
        [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, -2.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )
    outs = {}
    for impl in BEV_POOL_CHOICES:
        with torch.no_grad():
            outs[impl] = _lss(impl)(feats, b).bev
    for impl in BEV_POOL_CHOICES:
        torch.testing.assert_close(outs[impl], outs["naive"], rtol=1e-4, atol=1e-5)
    assert outs["naive"].abs().sum() > 0
