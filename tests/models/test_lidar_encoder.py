"""The pillar LiDAR encoder: scatter position, PFN features, output grid, geometry checks, empty clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import make_sample

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import Batch, collate
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.lidar.encoders import PillarEncoder, PillarFeatureNet, scatter_pillars
from contrastalign.models.lidar.voxelize import voxelize

SMALL = dict(
    pfn_channels=8,
    backbone_channels=[8, 16],
    layer_nums=[1, 1],
    layer_strides=[2, 2],
    fpn_channels=[8, 8],
    upsample_strides=[1, 2],
)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny convs run far faster on one thread than on two contended ones (the test machine has 2 cores)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def points_batch(points: np.ndarray, mask: np.ndarray | None = None) -> Batch:
    """A Batch carrying only points (the encoder reads nothing else)."""
    pts = torch.as_tensor(points, dtype=torch.float32)
    m = torch.ones(pts.shape[:2], dtype=torch.bool) if mask is None else torch.as_tensor(mask)
    B = pts.shape[0]
    return Batch(
        points=pts,
        points_mask=m,
        images=torch.zeros(B, 6, 3, 8, 8),
        intrinsics=torch.eye(3).repeat(B, 6, 1, 1),
        cam2lidar=torch.eye(4).repeat(B, 6, 1, 1),
        post_rot=torch.eye(3).repeat(B, 6, 1, 1),
        post_trans=torch.zeros(B, 6, 3),
        lidar_aug=torch.eye(4).repeat(B, 1, 1),
        image_valid=torch.ones(B, 6, dtype=torch.bool),
        gt_boxes=[torch.zeros(0, 9)] * B,
        gt_labels=[torch.zeros(0, dtype=torch.long)] * B,
    )


def test_scatter_puts_a_point_in_its_cell():
    # pcr x [-4, 4], y [-4, 4] at 1 m: x = 1.5 -> col 5; y = -2.5 -> row 1 (rows = y).
    pts = np.zeros((2, 1, 5), np.float32)
    pts[1, 0, :3] = [1.5, -2.5, 0.0]
    mask = np.array([[False], [True]])
    pil = voxelize(torch.from_numpy(pts), torch.from_numpy(mask), [-4, -4, -3, 4, 4, 1], [1.0, 1.0], 4, 100)
    feats = torch.arange(1.0, 4.0)[None]  # one pillar, 3 channels
    canvas = scatter_pillars(feats, pil.coords, 2, pil.grid_shape)
    assert canvas.shape == (2, 3, 8, 8)
    expected = torch.zeros(2, 3, 8, 8)
    expected[1, :, 1, 5] = feats[0]
    assert torch.equal(canvas, expected)
    # And that cell's metric centre is the grid's (x, y) for (row 1, col 5).
    centre = BEVGrid((-4.0, 4.0, 1.0), (-4.0, 4.0, 1.0)).cell_centres()[1, 5]
    assert centre.tolist() == [1.5, -2.5]


def test_pfn_point_features_are_pointpillars_decorations():
    pts = torch.tensor(
        [[[0.2, 0.3, -1.0, 10.0, 3.0], [0.6, 0.9, 0.0, 20.0, 4.0], [-3.5, 2.5, 0.5, 5.0, 1.0]]]
    )
    pil = voxelize(pts, torch.ones(1, 3, dtype=torch.bool), [-4, -4, -3, 4, 4, 1], [1.0, 1.0], 4, 100)
    pfn = PillarFeatureNet(5, 4, [-4, -4, -3, 4, 4, 1], [1.0, 1.0])
    f = pfn.point_inputs(pil)
    # Points 0 and 1 share pillar (row 4, col 4) centred at (0.5, 0.5); mean (0.4, 0.6, -0.5).
    expected = torch.tensor(
        [
            [0.2, 0.3, -1.0, 10.0, 3.0, -0.2, -0.3, -0.5, -0.3, -0.2],
            [0.6, 0.9, 0.0, 20.0, 4.0, 0.2, 0.3, 0.5, 0.1, 0.4],
            [-3.5, 2.5, 0.5, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    torch.testing.assert_close(f, expected)
    # Max over the pillar's points of ReLU(BN(linear)), checked against a direct evaluation.
    pfn.eval()
    out = pfn(pil)
    direct = torch.relu(pfn.norm(pfn.linear(expected)))
    torch.testing.assert_close(out[0], direct[:2].max(0).values)
    torch.testing.assert_close(out[1], direct[2])


@pytest.mark.parametrize(
    "grid_step,kwargs,pillar",
    [
        (1.0, SMALL, [0.5, 0.5]),
        (1.0, dict(SMALL, pillar_size=[0.5, 0.5]), [0.5, 0.5]),
        # Three stages with the first one brought down by a strided conv (upsample 0.5).
        (
            1.0,
            dict(
                pfn_channels=8,
                backbone_channels=[8, 8, 8],
                layer_nums=[0, 1, 0],
                layer_strides=[1, 2, 2],
                fpn_channels=[4, 4, 4],
                upsample_strides=[0.5, 1, 2],
            ),
            [0.5, 0.5],
        ),
        (2.0, dict(SMALL, layer_strides=[1, 2], upsample_strides=[0.5, 1]), [1.0, 1.0]),
    ],
)
def test_output_is_on_the_grid(grid_step, kwargs, pillar):
    enc = PillarEncoder([-16, -8, -3, 16, 8, 1], [-16, 16, grid_step], [-8, 8, grid_step], **kwargs)
    assert enc.pillar_size == pillar
    sample = make_sample(0)
    bev = enc(collate([sample, make_sample(1)]))
    grid = BEVGrid((-16.0, 16.0, grid_step), (-8.0, 8.0, grid_step))
    assert bev.shape == (2, enc.out_channels, grid.H, grid.W)
    assert torch.isfinite(bev).all()


def test_empty_and_single_point_clouds_train():
    enc = PillarEncoder([-8, -8, -3, 8, 8, 1], [-8, 8, 1.0], [-8, 8, 1.0], **SMALL)
    enc.train()
    for n_real in (0, 1):
        pts = np.zeros((2, 3, 5), np.float32)
        mask = np.zeros((2, 3), bool)
        mask[0, :n_real] = True
        bev = enc(points_batch(pts, mask))
        assert bev.shape == (2, 16, 16, 16) and torch.isfinite(bev).all()
        bev.sum().backward()
        assert all(torch.isfinite(p.grad).all() for p in enc.parameters() if p.grad is not None)
    enc.eval()
    assert torch.isfinite(enc(points_batch(np.zeros((1, 1, 5), np.float32), np.zeros((1, 1), bool)))).all()


def test_one_point_lights_exactly_its_pillar_on_the_canvas():
    # With one point, only its pillar is non-zero before the backbone.
    enc = PillarEncoder([-8, -8, -3, 8, 8, 1], [-8, 8, 1.0], [-8, 8, 1.0], **SMALL).eval()
    with torch.no_grad():  # every PFN channel reads the intensity only, so the pillar is non-zero
        enc.pfn.linear.weight.zero_()
        enc.pfn.linear.weight[:, 3] = 1.0
    pts = torch.tensor([[[2.2, -5.9, 0.0, 1.0, 0.0]]])
    pil = voxelize(pts, torch.ones(1, 1, dtype=torch.bool), enc.point_cloud_range, enc.pillar_size, 32, 100)
    canvas = scatter_pillars(enc.pfn(pil), pil.coords, 1, enc.canvas_shape)
    # 0.5 m pillars: col = floor((2.2 + 8) / 0.5) = 20, row = floor((-5.9 + 8) / 0.5) = 4.
    assert canvas.abs().sum(1).nonzero().tolist() == [[0, 4, 20]]


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        (dict(point_cloud_range=[-10, -8, -3, 8, 8, 1]), "differs from the BEV grid's xbound"),
        (dict(pillar_size=[0.4, 0.4]), "use pillar_size"),
        (dict(upsample_strides=[1, 1]), "land on different resolutions"),
        (
            dict(
                xbound=[-8, 8, 1.0],
                ybound=[-8, 8, 1.0],
                point_cloud_range=[-8, -8, -3, 8, 8, 1],
                layer_strides=[2, 4],
                upsample_strides=[1, 4],
            ),
            None,
        ),
        (
            dict(xbound=[-9.5, 9.5, 1.0], point_cloud_range=[-9.5, -8, -3, 9.5, 8, 1]),
            "not divisible by the backbone's stride",
        ),
    ],
)
def test_geometry_is_checked(kwargs, needle):
    args = dict(point_cloud_range=[-8, -8, -3, 8, 8, 1], xbound=[-8, 8, 1.0], ybound=[-8, 8, 1.0], **SMALL)
    args.update(kwargs)
    if needle is None:
        # Strides 2 then 4 (cumulative 8) on a 32-pillar canvas land on the grid: accepted.
        PillarEncoder(**args)
        return
    with pytest.raises(ValueError, match=needle):
        PillarEncoder(**args)


def test_wrong_point_feature_count_is_named():
    enc = PillarEncoder([-8, -8, -3, 8, 8, 1], [-8, 8, 1.0], [-8, 8, 1.0], point_features=4, **SMALL)
    with pytest.raises(ValueError, match="point_features=4"):
        enc(points_batch(np.zeros((1, 2, 5), np.float32)))


def _group_override(group: str, option: str) -> str:
    cfg = compose_config()
    return f"{group}={option}" if cfg.get(group) is not None else f"+{group}={option}"


def test_config_composes_and_instantiates_on_the_grid():
    from hydra.utils import instantiate

    cfg = compose_config(
        [
            _group_override("lidar", "pillars"),
            "grid.xbound=[-12.8,12.8,0.8]",
            "grid.ybound=[-12.8,12.8,0.8]",
            "grid.point_cloud_range=[-12.8,-12.8,-5,12.8,12.8,3]",
        ]
    )
    enc = instantiate(cfg.lidar)
    assert enc.pillar_size == pytest.approx([0.4, 0.4])
    bev = enc(collate([make_sample(0)]))
    assert bev.shape == (1, enc.out_channels, 32, 32)


def test_real_nuscenes_cloud_gives_a_finite_bev(nusc_mini2):
    path = sorted((nusc_mini2 / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    pts = np.fromfile(path, dtype=np.float32).reshape(1, -1, 5)
    enc = PillarEncoder([-54, -54, -5, 54, 54, 3], [-54, 54, 1.2], [-54, 54, 1.2], **SMALL)
    bev = enc(points_batch(pts))
    assert bev.shape == (1, 16, 90, 90) and torch.isfinite(bev).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scatter_matches_a_loop_forward_and_backward(seed):
    """The channel-major scatter (docs/performance.md) against a per-pillar loop: the same canvas,
    and each pillar's feature gradient is the upstream gradient at its cell."""
    g = torch.Generator().manual_seed(seed)
    B, ny, nx, C, P = 2, 5, 7, 4, 20
    cells = torch.randperm(B * ny * nx, generator=g)[:P]
    coords = torch.stack([cells // (ny * nx), (cells // nx) % ny, cells % nx], 1)
    feats = torch.randn(P, C, generator=g, requires_grad=True)
    canvas = scatter_pillars(feats, coords, B, (ny, nx))
    want = torch.zeros(B, C, ny, nx)
    for p in range(P):
        b, r, c = coords[p].tolist()
        want[b, :, r, c] = feats[p].detach()
    assert canvas.is_contiguous() and torch.equal(canvas, want)
    up = torch.randn(B, C, ny, nx, generator=g)
    (canvas * up).sum().backward()
    expect = torch.stack([up[b, :, r, c] for b, r, c in coords.tolist()])
    assert torch.equal(feats.grad, expect)
