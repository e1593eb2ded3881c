"""DepthLSS: the sparse LiDAR depth image, the depth branch's strides, depth supervision."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.collate import Batch
from contrastalign.models.camera.depth_loss import depth_bce_loss, depth_targets
from contrastalign.models.camera.depth_lss import DepthLSSTransform, dtransform_strides
from contrastalign.models.camera.encoder import ImageEncoder

H_IMG, W_IMG = 64, 176


def ring_batch(
    points: np.ndarray, mask: np.ndarray | None = None, seed: int = 0, augment: bool = True, H=H_IMG, W=W_IMG
) -> Batch:
    """One sample: a nuScenes-like ring of 6 cameras, optional image/LiDAR augmentation."""
    rng = np.random.default_rng(seed)
    yaws = np.radians([0.0, -55.0, 55.0, 180.0, 110.0, -110.0])
    K = np.zeros((1, 6, 3, 3))
    c2l = np.tile(np.eye(4), (1, 6, 1, 1))
    pr = np.tile(np.eye(3), (1, 6, 1, 1))
    pt = np.zeros((1, 6, 3))
    aug = np.eye(4)
    if augment:
        a = rng.uniform(-0.7, 0.7)
        aug[:3, :3] = rng.uniform(0.9, 1.1) * np.array(
            [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
        )
        aug[:3, 3] = rng.normal(scale=0.5, size=3)
    for n, yaw in enumerate(yaws):
        x, z = np.array([np.sin(yaw), -np.cos(yaw), 0.0]), np.array([np.cos(yaw), np.sin(yaw), 0.0])
        c2l[0, n, :3, :3] = np.stack([x, [0.0, 0.0, -1.0], z], 1)
        c2l[0, n, :3, 3] = [0.5, 0.0, 1.6]
        K[0, n] = [[0.8 * W, 0, W / 2], [0, 0.8 * W, H / 2], [0, 0, 1]]
        if augment:
            t = math.radians(rng.uniform(-5, 5))
            A = rng.uniform(0.9, 1.1) * np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
            if rng.random() < 0.5:
                A = A @ np.diag([-1.0, 1.0])  # horizontal flip
            c = np.array([W, H]) / 2
            pr[0, n, :2, :2] = A
            pt[0, n, :2] = c - A @ c + rng.uniform(-3, 3, 2)
    P = len(points)
    pts = np.zeros((1, max(P, 1), 5), dtype=np.float32)
    pts[0, :P, :3] = points
    m = np.zeros((1, max(P, 1)), dtype=bool)
    m[0, :P] = True if mask is None else mask
    f = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))  # noqa: E731
    return Batch(
        points=torch.from_numpy(pts),
        points_mask=torch.from_numpy(m),
        images=torch.from_numpy(rng.random((1, 6, 3, H, W), dtype=np.float32)),
        intrinsics=f(K),
        cam2lidar=f(c2l),
        post_rot=f(pr),
        post_trans=f(pt),
        lidar_aug=f(aug[None]),
        image_valid=torch.ones(1, 6, dtype=torch.bool),
        gt_boxes=[],
        gt_labels=[],
    )


def expected_depth_image(batch: Batch, H: int, W: int) -> np.ndarray:
    """NumPy reference: project each real point through the documented chain, keep the nearest
    point per pixel (pixel = nearest integer coordinates)."""
    out = np.zeros((6, H, W))
    pts = batch.points[0, :, :3].double().numpy()
    mask = batch.points_mask[0].numpy()
    aug = batch.lidar_aug[0].double().numpy()
    for n in range(6):
        K = batch.intrinsics[0, n].double().numpy()
        c2l = batch.cam2lidar[0, n].double().numpy()
        pr, pt = batch.post_rot[0, n].double().numpy(), batch.post_trans[0, n].double().numpy()
        best: dict[tuple[int, int], float] = {}
        for p, ok in zip(pts, mask):
            if not ok:
                continue
            x_cam = (np.linalg.inv(c2l) @ np.linalg.inv(aug) @ np.append(p, 1.0))[:3]
            uvd = K @ x_cam
            if uvd[2] <= 1e-3:
                continue
            u, v, _ = pr @ np.array([uvd[0] / uvd[2], uvd[1] / uvd[2], 1.0]) + pt
            col, row = math.floor(u + 0.5), math.floor(v + 0.5)
            if 0 <= col < W and 0 <= row < H:
                best[(row, col)] = min(best.get((row, col), np.inf), uvd[2])
        for (row, col), d in best.items():
            out[n, row, col] = d
    return out


def small_depth_lss(**kw) -> DepthLSSTransform:
    args = dict(
        in_channels=16,
        out_channels=8,
        image_size=(H_IMG, W_IMG),
        feature_stride=8,
        xbound=(-24.0, 24.0, 0.75),
        ybound=(-24.0, 24.0, 0.75),
        dbound=(1.0, 31.0, 1.0),
    )
    args.update(kw)
    return DepthLSSTransform(**args)


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    r, phi = rng.uniform(2, 40, n), rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-2, 2, n)], 1)


# ---------------------------------------------------------------- sparse depth image
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), augment=st.booleans())
def test_sparse_depth_image_matches_numpy_projection(seed, augment):
    rng = np.random.default_rng(seed)
    pts = random_points(rng, 300)
    # Duplicates along a ray (same pixel, two depths) check that the nearest point wins.
    pts = np.concatenate([pts, pts[:50] * 1.7], 0)
    b = ring_batch(pts, seed=seed, augment=augment)
    got = small_depth_lss().depth_inputs(b, (H_IMG, W_IMG))
    assert got.shape == (6, 1, H_IMG, W_IMG)
    np.testing.assert_allclose(got[:, 0].numpy(), expected_depth_image(b, H_IMG, W_IMG), rtol=1e-5, atol=1e-4)


def test_known_point_lands_on_its_pixel():
    """No augmentation, CAM_FRONT looks along +x: a point 10 m ahead, 1 m left, at camera height."""
    b = ring_batch(np.array([[10.5, 1.0, 1.6]]), augment=False)
    img = small_depth_lss().depth_inputs(b, (H_IMG, W_IMG))
    # x_cam = (-1, 0, 10): u = 0.8 * 176 * (-0.1) + 88 = 73.92 -> column 74; v = 32 -> row 32.
    assert img[0, 0, 32, 74].item() == pytest.approx(10.0)
    assert torch.count_nonzero(img).item() == 1


def test_masked_and_behind_points_are_ignored():
    pts = np.array([[10.5, 1.0, 1.6], [10.5, 1.0, 1.6], [-10.0, 0.0, 1.6]])
    b = ring_batch(pts, mask=np.array([False, False, True]), augment=False)
    img = small_depth_lss().depth_inputs(b, (H_IMG, W_IMG))
    assert img[0].abs().sum() == 0  # the masked points would be in CAM_FRONT; the third is behind it
    assert img[3].abs().sum() > 0  # ... and in front of CAM_BACK


def test_empty_point_cloud_gives_zero_depth_and_finite_output():
    vt = small_depth_lss(depth_loss_weight=1.0).train()
    b = ring_batch(np.zeros((0, 3)))
    assert not vt.depth_inputs(b, (H_IMG, W_IMG)).any()
    out = vt(torch.randn(1, 6, 16, 8, 22), b)
    assert torch.isfinite(out.bev).all() and torch.isfinite(out.depth).all()
    loss = out.losses["loss_depth"]
    assert loss.item() == 0.0 and loss.requires_grad


# ---------------------------------------------------------------- strides
def test_dtransform_strides():
    assert dtransform_strides(8) == [4, 2]  # BEVFusion
    assert dtransform_strides(16) == [4, 4]
    assert dtransform_strides(32) == [4, 4, 2]
    assert dtransform_strides(4) == [4, 1]
    with pytest.raises(ValueError, match="power of two"):
        dtransform_strides(12)


@pytest.mark.parametrize("stride", [4, 8, 16])
def test_depth_branch_reaches_the_feature_stride_on_odd_sizes(stride):
    H, W = 70, 150  # not multiples of the stride: every stage rounds up
    enc = ImageEncoder("tiny", out_channels=16, stride=stride).eval()
    vt = small_depth_lss(image_size=(H, W), feature_stride=stride).eval()
    b = ring_batch(random_points(np.random.default_rng(0), 500), H=H, W=W)
    with torch.no_grad():
        feats = enc(b.images.flatten(0, 1))
        assert feats.shape[-2:] == (math.ceil(H / stride), math.ceil(W / stride))
        out = vt(feats.unflatten(0, (1, 6)), b)
    assert out.depth.shape[-2:] == feats.shape[-2:] and torch.isfinite(out.bev).all()


def test_bevfusion_layer_layout():
    vt = small_depth_lss()
    convs = [m for m in vt.dtransform if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
        (1, 8, 1, 1),
        (8, 32, 5, 4),
        (32, 64, 5, 2),
    ]
    convs = [m for m in vt.depthnet if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size[0]) for c in convs] == [
        (16 + 64, 16, 3),
        (16, 16, 3),
        (16, vt.D + 8, 1),
    ]


# ---------------------------------------------------------------- subclass hook
class TwoChannelDepth(DepthLSSTransform):
    """What a LocalAlign-style subclass does: more depth channels from its own rasteriser."""

    def depth_inputs(self, batch, img_hw):
        d = super().depth_inputs(batch, img_hw)
        return torch.cat([d, (d > 0).to(d.dtype)], 1)


def test_subclass_can_replace_the_depth_inputs():
    b = ring_batch(random_points(np.random.default_rng(1), 500))
    vt = TwoChannelDepth(depth_in_channels=2, **_small_kwargs())
    out = vt(torch.randn(1, 6, 16, 8, 22), b)
    assert out.bev.shape == (1, 8, 64, 64)
    wrong = TwoChannelDepth(**_small_kwargs())  # depth_in_channels left at 1
    with pytest.raises(ValueError, match=r"depth_inputs must return \(B\*6, 1,"):
        wrong(torch.randn(1, 6, 16, 8, 22), b)


def _small_kwargs() -> dict:
    return dict(
        in_channels=16,
        out_channels=8,
        image_size=(H_IMG, W_IMG),
        feature_stride=8,
        xbound=(-24.0, 24.0, 0.75),
        ybound=(-24.0, 24.0, 0.75),
        dbound=(1.0, 31.0, 1.0),
    )


# ---------------------------------------------------------------- depth supervision
def test_depth_targets_hand_case():
    """One camera, image 64 x 176, features 8 x 22, bins 1, 2, ..., 30 m."""
    uv = torch.tensor(
        [[35.0, 20.0], [36.0, 21.0], [100.0, 50.0], [150.0, 10.0], [10.0, 60.0], [170.0, 5.0], [-3.0, 5.0]]
    )
    depth = torch.tensor([10.3, 12.0, 40.0, 0.6, 0.4, 29.6, 5.0])
    valid = torch.ones(7, dtype=torch.bool)
    t = depth_targets(
        uv[None, None], depth[None, None], valid[None, None], (64, 176), (8, 22), (1.0, 31.0, 1.0)
    )
    assert t.shape == (1, 8, 22)
    # col = round(u * 21 / 175), row = round(v * 7 / 63); bin = round(d - 1).
    expect = {(2, 4): 9, (1, 18): 0, (1, 20): 29}  # 10.3 m beats 12 m; 0.6 m -> bin 0 (1 m)
    # 40 m is beyond the last bin, 0.4 m below the first, u = -3 off the image: no target.
    assert {(int(r), int(c)): int(t[0, r, c]) for r, c in torch.nonzero(t[0] >= 0)} == expect


def test_depth_bce_hand_computed():
    probs = torch.tensor([[[[0.7, 0.1]], [[0.2, 0.3]], [[0.1, 0.6]]]])  # (1, D=3, 1, 2)
    target = torch.tensor([[[0, -1]]])  # only the first pixel has a target, bin 0
    p = np.array([0.7, 0.2, 0.1])
    y = np.array([1.0, 0.0, 0.0])
    expect = -(y * np.log(p) + (1 - y) * np.log(1 - p)).sum()
    assert depth_bce_loss(probs, target).item() == pytest.approx(expect, rel=1e-5)


def test_depth_bce_is_finite_at_saturated_probabilities_and_zero_without_targets():
    probs = torch.zeros(2, 4, 3, 3)
    probs[:, 0] = 1.0
    target = torch.full((2, 3, 3), 2)
    assert torch.isfinite(depth_bce_loss(probs, target))
    p = torch.rand(2, 4, 3, 3, requires_grad=True)
    loss = depth_bce_loss(p, torch.full((2, 3, 3), -1))
    loss.backward()
    assert loss.item() == 0.0 and p.grad is not None and not p.grad.any()


def test_depth_loss_from_lidar_in_depth_lss():
    vt = small_depth_lss(depth_loss_weight=3.0).train()
    b = ring_batch(random_points(np.random.default_rng(2), 3000))
    x = torch.randn(1, 6, 16, 8, 22)
    loss = vt(x, b).losses["loss_depth"]
    assert torch.isfinite(loss) and loss.item() > 0
    # The weight multiplies the loss: the same model at weight 1 gives a third.
    vt.depth_loss_weight = 1.0
    assert vt(x, b).losses["loss_depth"].item() == pytest.approx(loss.item() / 3.0, rel=1e-4)
