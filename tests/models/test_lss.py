"""LSS: the frustum, the geometry against an independent NumPy projection (with image and LiDAR
augmentation, and on the real nuScenes rig), splatting, gradients and the config."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.collate import Batch
from contrastalign.geometry.transforms import quat_to_matrix
from contrastalign.models.camera.depth_lss import DepthLSSTransform
from contrastalign.models.camera.encoder import ImageEncoder
from contrastalign.models.camera.lss import (
    LSSTransform,
    depth_bins,
    frustum_to_lidar,
    make_frustum,
    project_points,
)


# ---------------------------------------------------------------- independent NumPy rig + chain
def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return quat_to_matrix(rng.normal(size=4))


def image_aug(rng: np.random.Generator, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize, crop, flip and rotate about the crop centre (BEVFusion's image augmentation),
    composed as 2-D affine maps: (3, 3) post_rot with [0, 0, 1] last row, (3,) post_trans."""
    s = rng.uniform(0.38, 0.55)
    A, b = s * np.eye(2), -np.array([rng.uniform(0, 40), rng.uniform(0, 30)])
    if rng.random() < 0.5:
        F_, c = np.diag([-1.0, 1.0]), np.array([W, 0.0])
        A, b = F_ @ A, F_ @ b + c
    t = math.radians(rng.uniform(-5.4, 5.4))
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    centre = np.array([W, H]) / 2
    A, b = R @ A, R @ b + (centre - R @ centre)
    post_rot = np.eye(3)
    post_rot[:2, :2] = A
    return post_rot, np.array([b[0], b[1], 0.0])


def lidar_aug(rng: np.random.Generator) -> np.ndarray:
    """Rotation about z, scale, a random flip, translation (BEVFusion's 3-D augmentation)."""
    a = rng.uniform(-math.pi / 4, math.pi / 4)
    M = rng.uniform(0.9, 1.1) * np.array(
        [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    )
    flip = [np.eye(3), np.diag([1.0, -1.0, 1.0]), np.diag([-1.0, 1.0, 1.0])][rng.integers(3)]
    T = np.eye(4)
    T[:3, :3] = M @ flip
    T[:3, 3] = rng.normal(scale=0.5, size=3)
    return T


def random_calibration(rng: np.random.Generator, B: int, N: int, H: int, W: int, augment: bool):
    K = np.zeros((B, N, 3, 3))
    c2l = np.tile(np.eye(4), (B, N, 1, 1))
    pr = np.tile(np.eye(3), (B, N, 1, 1))
    pt = np.zeros((B, N, 3))
    aug = np.tile(np.eye(4), (B, 1, 1))
    for b in range(B):
        if augment:
            aug[b] = lidar_aug(rng)
        for n in range(N):
            f = rng.uniform(800, 1300)
            K[b, n] = [
                [f, 0, rng.uniform(700, 900)],
                [0, f * rng.uniform(0.98, 1.02), rng.uniform(400, 500)],
                [0, 0, 1],
            ]
            c2l[b, n, :3, :3] = random_rotation(rng)
            c2l[b, n, :3, 3] = rng.normal(scale=1.0, size=3)
            if augment:
                pr[b, n], pt[b, n] = image_aug(rng, H, W)
    return K, c2l, pr, pt, aug


def numpy_project(p, K, c2l, post_rot, post_trans, aug):
    """The documented chain, written out: augmented LiDAR point -> (u', v', depth)."""
    x_cam = np.linalg.inv(c2l) @ np.linalg.inv(aug) @ np.append(p, 1.0)
    uvd = K @ x_cam[:3]
    uv = uvd[:2] / uvd[2]
    uv_aug = post_rot @ np.array([uv[0], uv[1], 1.0]) + post_trans
    return uv_aug[0], uv_aug[1], uvd[2]


def t64(*arrays):
    return [torch.from_numpy(np.asarray(a, dtype=np.float64)) for a in arrays]


# ---------------------------------------------------------------- frustum
def test_depth_bins_bevfusion():
    d = depth_bins([1.0, 60.0, 0.5])
    assert d.numel() == 118 and d[0].item() == 1.0 and d[-1].item() == 59.5
    assert torch.allclose(d[1:] - d[:-1], torch.full((117,), 0.5))
    with pytest.raises(ValueError, match="dbound"):
        depth_bins([5.0, 1.0, 0.5])


def test_frustum_pixel_grid():
    f = make_frustum((256, 704), (32, 88), [1.0, 60.0, 0.5])
    assert f.shape == (118, 32, 88, 3)
    np.testing.assert_allclose(f[0, 0, :, 0].numpy(), np.linspace(0, 703, 88), rtol=1e-6)
    np.testing.assert_allclose(f[0, :, 0, 1].numpy(), np.linspace(0, 255, 32), rtol=1e-6)
    assert f[7, 3, 5, 2].item() == 1.0 + 7 * 0.5


# ---------------------------------------------------------------- geometry vs NumPy projection
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), augment=st.booleans())
def test_frustum_point_maps_back_to_the_projected_lidar_point(seed, augment):
    rng = np.random.default_rng(seed)
    B, N, H, W = 2, 3, 900, 1600
    K, c2l, pr, pt, aug = random_calibration(rng, B, N, H, W, augment)
    frustum = np.zeros((B, N, 3))
    points = np.zeros((B, N, 3))
    for b in range(B):
        for n in range(N):
            # A LiDAR point in front of camera n at 1..60 m; then project it independently.
            x_cam = np.array([rng.uniform(-0.7, 0.7), rng.uniform(-0.4, 0.4), 1.0]) * rng.uniform(1, 60)
            p = (aug[b] @ c2l[b, n] @ np.append(x_cam, 1.0))[:3]
            u, v, d = numpy_project(p, K[b, n], c2l[b, n], pr[b, n], pt[b, n], aug[b])
            frustum[b, n] = (u, v, d)
            points[b, n] = p
    Kt, c2lt, prt, ptt, augt = t64(K, c2l, pr, pt, aug)
    # frustum_to_lidar shares its frustum points across cameras: evaluate all, take the diagonal.
    geom = frustum_to_lidar(torch.from_numpy(frustum.reshape(-1, 3)), Kt, c2lt, prt, ptt, augt)
    got = geom.view(B, N, B, N, 3)[
        torch.arange(B)[:, None], torch.arange(N)[None, :], torch.arange(B)[:, None], torch.arange(N)[None, :]
    ]
    np.testing.assert_allclose(got.numpy(), points, rtol=0, atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), augment=st.booleans())
def test_project_points_matches_numpy_chain(seed, augment):
    rng = np.random.default_rng(seed)
    B, N, H, W = 2, 3, 900, 1600
    K, c2l, pr, pt, aug = random_calibration(rng, B, N, H, W, augment)
    pts = rng.normal(scale=20.0, size=(B, 20, 3))
    uv, depth, in_front = project_points(*t64(pts, K, c2l, pr, pt, aug))
    for b in range(B):
        for n in range(N):
            for i in range(20):
                u, v, d = numpy_project(pts[b, i], K[b, n], c2l[b, n], pr[b, n], pt[b, n], aug[b])
                assert bool(in_front[b, n, i]) == (d > 1e-3)
                np.testing.assert_allclose(depth[b, n, i].item(), d, rtol=1e-9, atol=1e-9)
                if d > 1e-3:
                    np.testing.assert_allclose(uv[b, n, i].numpy(), [u, v], rtol=1e-7, atol=1e-6)


def test_geometry_float32_is_accurate_enough():
    """The model runs in float32: at 60 m the geometry must stay within a few millimetres."""
    rng = np.random.default_rng(3)
    K, c2l, pr, pt, aug = random_calibration(rng, 1, 6, 256, 704, augment=True)
    fr = make_frustum((256, 704), (32, 88), [1.0, 60.0, 0.5])
    g32 = frustum_to_lidar(fr, *[t.float() for t in t64(K, c2l, pr, pt, aug)])
    g64 = frustum_to_lidar(fr.double(), *t64(K, c2l, pr, pt, aug))
    assert (g32.double() - g64).abs().max().item() < 5e-3


# ---------------------------------------------------------------- the real nuScenes rig
def _nusc_rig(root: Path):
    """Calibration and LiDAR points of the first keyframe, read straight from the JSON tables."""
    tables = root / "v1.0-mini"
    channel = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    calib = {c["token"]: c for c in json.loads((tables / "calibrated_sensor.json").read_text())}
    sample = json.loads((tables / "sample.json").read_text())[0]["token"]
    sds = [
        d
        for d in json.loads((tables / "sample_data.json").read_text())
        if d["sample_token"] == sample and d["is_key_frame"]
    ]
    by_channel = {channel[calib[d["calibrated_sensor_token"]]["sensor_token"]]: d for d in sds}

    def to_ego(c):
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(np.array(c["rotation"]))
        T[:3, 3] = c["translation"]
        return T

    lidar = by_channel["LIDAR_TOP"]
    lidar2ego = to_ego(calib[lidar["calibrated_sensor_token"]])
    cams = ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
    K = np.stack(
        [np.array(calib[by_channel[c]["calibrated_sensor_token"]]["camera_intrinsic"]) for c in cams]
    )
    c2l = np.stack(
        [np.linalg.inv(lidar2ego) @ to_ego(calib[by_channel[c]["calibrated_sensor_token"]]) for c in cams]
    )
    points = np.fromfile(root / lidar["filename"], dtype=np.float32).reshape(-1, 5)
    return K, c2l, points


def test_real_rig_projection_and_geometry_round_trip(nusc_mini2):
    K, c2l, points = _nusc_rig(nusc_mini2)
    # 1600 x 900 resized by 0.48 and cropped to 704 x 256 (BEVFusion's test-time transform).
    s = 0.48
    pr = np.tile(np.diag([s, s, 1.0]), (6, 1, 1))
    pt = np.tile(np.array([-32.0, -176.0, 0.0]), (6, 1))
    aug = lidar_aug(np.random.default_rng(0))
    pts_aug = points[:, :3] @ aug[:3, :3].T + aug[:3, 3]
    Kt, c2lt, prt, ptt, augt = (t.float()[None] for t in t64(K, c2l, pr, pt, aug[None]))
    augt = augt[0]
    uv, depth, in_front = project_points(torch.from_numpy(pts_aug).float()[None], Kt, c2lt, prt, ptt, augt)
    on_img = (
        in_front[0]
        & (uv[0, ..., 0] >= 0)
        & (uv[0, ..., 0] < 704)
        & (uv[0, ..., 1] >= 0)
        & (uv[0, ..., 1] < 256)
    )
    assert on_img.any(0).float().mean() > 0.2  # the 6 cameras see a good part of the sweep
    # The LiDAR frame of LIDAR_TOP has y forward: what CAM_FRONT sees lies ahead (before augmentation).
    assert points[on_img[0].numpy(), 1].mean() > 5.0
    for n in range(6):
        idx = torch.nonzero(on_img[n]).squeeze(1)[:200]
        for i in idx[:20].tolist():
            u, v, d = numpy_project(pts_aug[i].astype(np.float64), K[n], c2l[n], pr[n], pt[n], aug)
            np.testing.assert_allclose(uv[0, n, i].numpy(), [u, v], atol=2e-2)
        fr = torch.cat([uv[0, n, idx], depth[0, n, idx, None]], -1)
        back = frustum_to_lidar(
            fr, Kt[:, n : n + 1], c2lt[:, n : n + 1], prt[:, n : n + 1], ptt[:, n : n + 1], augt
        )
        np.testing.assert_allclose(back[0, 0].numpy(), pts_aug[idx.numpy()], atol=5e-3)


# ---------------------------------------------------------------- LSSTransform
def make_batch(B: int, H: int, W: int, n_points: int = 0, seed: int = 0, augment: bool = False) -> Batch:
    """A 6-camera ring 1.6 m up (nuScenes-like yaws), intrinsics for H x W, optional augmentation."""
    rng = np.random.default_rng(seed)
    yaws = np.radians([0.0, -55.0, 55.0, 180.0, 110.0, -110.0])
    K = np.zeros((B, 6, 3, 3))
    c2l = np.tile(np.eye(4), (B, 6, 1, 1))
    pr = np.tile(np.eye(3), (B, 6, 1, 1))
    pt = np.zeros((B, 6, 3))
    aug = np.tile(np.eye(4), (B, 1, 1))
    for b in range(B):
        if augment:
            aug[b] = lidar_aug(rng)
        for n, a in enumerate(yaws):
            x, z = np.array([np.sin(a), -np.cos(a), 0.0]), np.array([np.cos(a), np.sin(a), 0.0])
            c2l[b, n, :3, :3] = np.stack([x, [0.0, 0.0, -1.0], z], 1)
            c2l[b, n, :3, 3] = [0.5, 0.0, 1.6]
            K[b, n] = [[0.8 * W, 0, W / 2], [0, 0.8 * W, H / 2], [0, 0, 1]]
            if augment:
                # Small in-place augmentation: scale about the centre, shift, slight rotation.
                t = math.radians(rng.uniform(-5, 5))
                A = rng.uniform(0.9, 1.1) * np.array(
                    [[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]
                )
                c = np.array([W, H]) / 2
                pr[b, n, :2, :2] = A
                pt[b, n, :2] = c - A @ c + rng.uniform(-3, 3, 2)
    pts = np.zeros((B, max(n_points, 1), 5), dtype=np.float32)
    if n_points:
        r = rng.uniform(3, 30, (B, n_points))
        phi = rng.uniform(-np.pi, np.pi, (B, n_points))
        pts[..., 0], pts[..., 1] = r * np.cos(phi), r * np.sin(phi)
        pts[..., 2] = rng.uniform(-1.5, 1.0, (B, n_points))
    mask = np.zeros((B, max(n_points, 1)), dtype=bool)
    mask[:, :n_points] = True
    f = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))  # noqa: E731
    return Batch(
        points=torch.from_numpy(pts),
        points_mask=torch.from_numpy(mask),
        images=torch.from_numpy(rng.random((B, 6, 3, H, W), dtype=np.float32)),
        intrinsics=f(K),
        cam2lidar=f(c2l),
        post_rot=f(pr),
        post_trans=f(pt),
        lidar_aug=f(aug),
        image_valid=torch.ones(B, 6, dtype=torch.bool),
        gt_boxes=[],
        gt_labels=[],
    )


def small_lss(cls=LSSTransform, **kw) -> LSSTransform:
    args = dict(
        in_channels=16,
        out_channels=8,
        image_size=(64, 176),
        feature_stride=8,
        xbound=(-24.0, 24.0, 0.75),
        ybound=(-24.0, 24.0, 0.75),
        zbound=(-10.0, 10.0, 20.0),
        dbound=(1.0, 31.0, 1.0),
    )
    args.update(kw)
    return cls(**args)


def test_lss_forward_shapes_and_depth_distribution():
    vt = small_lss(downsample=2).eval()
    b = make_batch(2, 64, 176, augment=True)
    out = vt(torch.randn(2, 6, 16, 8, 22), b)
    assert out.bev.shape == (2, 8, 64, 64)  # 48 m / 0.75 m, pooled at 0.375 m then downsampled
    assert out.depth.shape == (2, 6, 30, 8, 22)
    torch.testing.assert_close(out.depth.sum(2), torch.ones(2, 6, 8, 22))
    assert torch.isfinite(out.bev).all() and out.losses == {}
    assert vt.out_channels == 8 and vt.pool_grid.W == 128


def _numpy_backproject(batch: Batch, b: int, n: int, u: float, v: float, d: float) -> np.ndarray:
    """Inverse of the chain, written with matrix inverses (independent of ``frustum_to_lidar``)."""
    K, c2l = batch.intrinsics[b, n].double().numpy(), batch.cam2lidar[b, n].double().numpy()
    pr, pt = batch.post_rot[b, n].double().numpy(), batch.post_trans[b, n].double().numpy()
    aug = batch.lidar_aug[b].double().numpy()
    pix = np.linalg.solve(pr, np.array([u, v, 1.0]) - pt)
    x_cam = d * (np.linalg.inv(K) @ pix)
    return (aug @ c2l @ np.append(x_cam, 1.0))[:3]


@pytest.mark.parametrize("impl", ["fast", "fused", "sort_interval", "naive"])
def test_splat_puts_each_pixel_at_its_cell(impl):
    """Depth all on bin k and context 1: the BEV counts frustum points per cell at depth d_k."""
    vt = small_lss(bev_pool=impl).eval()
    k = 9  # d = 10 m
    with torch.no_grad():
        vt.depthnet.weight.zero_()
        vt.depthnet.bias.zero_()
        vt.depthnet.bias[k] = 60.0
        vt.depthnet.bias[vt.D :] = 1.0
    b = make_batch(1, 64, 176, augment=True, seed=5)
    with torch.no_grad():
        bev = vt(torch.zeros(1, 6, 16, 8, 22), b).bev
    expect = np.zeros((64, 64))
    us, vs = np.linspace(0, 175, 22), np.linspace(0, 63, 8)
    for n in range(6):
        for v in vs:
            for u in us:
                x, y, _ = _numpy_backproject(b, 0, n, u, v, 10.0)
                col, row = math.floor((x + 24) / 0.75), math.floor((y + 24) / 0.75)
                if 0 <= col < 64 and 0 <= row < 64:
                    expect[row, col] += 1
    assert expect.sum() == 6 * 8 * 22  # everything at 10 m lies inside +-24 m
    for c in range(8):
        np.testing.assert_allclose(bev[0, c].numpy(), expect, atol=1e-4)


def test_bev_mass_equals_context_mass():
    """Softmax depth sums to 1 per pixel, so pooled mass = context summed over pixels."""
    vt = small_lss(
        xbound=(-200.0, 200.0, 4.0), ybound=(-200.0, 200.0, 4.0), zbound=(-50.0, 50.0, 100.0)
    ).eval()
    b = make_batch(1, 64, 176, augment=True, seed=2)
    x = torch.randn(1, 6, 16, 8, 22)
    with torch.no_grad():
        bev = vt(x, b).bev
        ctx = vt.depthnet(x.flatten(0, 1))[:, vt.D :]
    torch.testing.assert_close(bev.sum((0, 2, 3)), ctx.sum((0, 2, 3)), rtol=1e-4, atol=1e-3)


def test_invalid_cameras_contribute_nothing():
    vt = small_lss().eval()
    b = make_batch(1, 64, 176)
    b.image_valid[:] = False
    assert not vt(torch.randn(1, 6, 16, 8, 22), b).bev.any()


def test_z_bins_become_channels():
    vt = small_lss(zbound=(-10.0, 10.0, 5.0)).eval()  # 4 z bins -> 1x1 conv from 32 to 8 channels
    out = vt(torch.randn(1, 6, 16, 8, 22), make_batch(1, 64, 176))
    assert out.bev.shape == (1, 8, 64, 64)


def test_depth_loss_only_when_training_and_weighted():
    b = make_batch(1, 64, 176, n_points=3000, seed=1)
    x = torch.randn(1, 6, 16, 8, 22)
    vt = small_lss(depth_loss_weight=0.5).train()
    loss = vt(x, b).losses["loss_depth"]
    assert torch.isfinite(loss) and loss.item() > 0
    assert vt.eval()(x, b).losses == {}
    assert small_lss().train()(x, b).losses == {}


@pytest.mark.parametrize("cls", [LSSTransform, DepthLSSTransform])
def test_every_parameter_of_encoder_and_view_transform_gets_a_gradient(cls):
    torch.manual_seed(0)
    enc = ImageEncoder("tiny", out_channels=16, stride=8).train()
    vt = small_lss(cls, downsample=2, depth_loss_weight=1.0).train()
    b = make_batch(2, 64, 176, n_points=4000, seed=3, augment=True)
    feats = enc(b.images.flatten(0, 1)).unflatten(0, (2, 6))
    out = vt(feats, b)
    (out.bev.square().mean() + sum(out.losses.values())).backward()
    for name, p in [*enc.named_parameters(prefix="encoder"), *vt.named_parameters(prefix="vt")]:
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
        assert p.grad.abs().sum() > 0, f"{name} has an all-zero gradient"


def test_input_errors_name_the_setting():
    vt = small_lss()
    b = make_batch(1, 64, 176)
    with pytest.raises(ValueError, match="feature_stride"):
        vt(torch.randn(1, 6, 16, 4, 11), b)
    with pytest.raises(ValueError, match="image.height/image.width"):
        vt(torch.randn(1, 6, 16, 8, 22), make_batch(1, 32, 176))
    with pytest.raises(ValueError, match=r"\(B, 6, 16, h, w\)"):
        vt(torch.randn(1, 6, 12, 8, 22), b)
    with pytest.raises(ValueError, match="view_transform.bev_pool"):
        small_lss(bev_pool="cuda")
    with pytest.raises(ValueError, match="downsample"):
        small_lss(downsample=0)
    with pytest.raises(ValueError, match="xbound"):
        small_lss(xbound=(-24.0, 24.0, 0.7))


# ---------------------------------------------------------------- config
def _group(name: str, option: str) -> str:
    """``name=option``, or ``+name=option`` while the group is not in the defaults list."""
    from contrastalign.config.compose import compose_config

    return f"{'' if compose_config().get(name) is not None else '+'}{name}={option}"


@pytest.mark.parametrize("option", ["lss", "depth_lss"])
def test_config_instantiates_and_runs(option):
    from hydra.utils import instantiate

    from contrastalign.config.compose import compose_config

    cfg = compose_config(
        [
            _group("backbone", "tiny"),
            _group("view_transform", option),
            "image.height=64",
            "image.width=176",
            "grid.xbound=[-24.0,24.0,0.75]",
            "grid.ybound=[-24.0,24.0,0.75]",
            "grid.dbound=[1.0,31.0,1.0]",
            "view_transform.out_channels=8",
        ]
    )
    enc = instantiate(cfg.backbone)
    vt = instantiate(cfg.view_transform, in_channels=enc.out_channels)
    assert isinstance(vt, LSSTransform) and vt.D == 30 and vt.feature_stride == enc.stride
    assert isinstance(vt, DepthLSSTransform) == (option == "depth_lss")
    b = make_batch(1, 64, 176, n_points=500)
    out = vt(enc(b.images.flatten(0, 1)).unflatten(0, (1, 6)), b)
    assert out.bev.shape == (1, 8, 64, 64)


def test_config_defaults_are_bevfusion():
    from contrastalign.config.compose import ConfigError, compose_config

    # The paper's sizes are preset=nuscenes (the default demo preset shrinks them).
    cfg = compose_config(
        ["preset=nuscenes", _group("backbone", "tiny"), _group("view_transform", "depth_lss")]
    )
    vt = cfg.view_transform
    assert vt.out_channels == 80 and list(vt.dbound) == [1.0, 60.0, 0.5] and vt.bev_pool == "fast"
    assert vt.depth_loss_weight == 0.0 and list(vt.image_size) == [cfg.image.height, cfg.image.width]
    assert list(vt.dtransform_channels) == [8, 32, 64] and vt.downsample == 2
    with pytest.raises(ConfigError, match="typo"):
        compose_config([_group("backbone", "tiny"), _group("view_transform", "lss"), "view_transform.typo=1"])
