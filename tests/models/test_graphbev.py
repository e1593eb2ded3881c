"""GraphBEV GlobalAlign and ``fusion=graphbev``: the warp convention, the shift supervision, learning
to undo a shift, gradients, degenerate inputs, config composition and a full detector step."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from factories import make_sample
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.models.camera.graph_depth import GraphDepthLSSTransform
from contrastalign.models.fusion.concat import ConvFuser
from contrastalign.models.fusion.graphbev import GlobalAlign, GraphBEVFusion, warp_bev

H_IMG, W_IMG = 96, 160


def shift_field(s: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """(B, 2) per-sample offsets in cells -> (B, 2, H, W) constant fields."""
    return s[:, :, None, None].expand(s.shape[0], 2, H, W).contiguous()


# ---------------------------------------------------------------- warp convention
def test_zero_offset_is_the_identity():
    bev = torch.randn(2, 5, 13, 17)
    torch.testing.assert_close(warp_bev(bev, torch.zeros(2, 2, 13, 17)), bev, atol=1e-5, rtol=0)


@settings(max_examples=40, deadline=None)
@given(
    i=st.integers(0, 11),
    j=st.integers(0, 14),
    ox=st.integers(-4, 4),
    oy=st.integers(-4, 4),
    c=st.integers(0, 2),
)
def test_integer_offset_moves_a_one_hot_feature_by_minus_the_offset(i, j, ox, oy, c):
    """warped[i, j] = bev[i + oy, j + ox]: the feature at (i, j) lands at (i - oy, j - ox), or leaves the grid."""
    H, W = 12, 15
    bev = torch.zeros(1, 3, H, W)
    bev[0, c, i, j] = 1.0
    out = warp_bev(bev, shift_field(torch.tensor([[float(ox), float(oy)]]), H, W))
    expect = torch.zeros_like(bev)
    if 0 <= i - oy < H and 0 <= j - ox < W:
        expect[0, c, i - oy, j - ox] = 1.0
    torch.testing.assert_close(out, expect, atol=1e-5, rtol=0)


def test_half_cell_offset_splits_a_feature_between_two_cells():
    bev = torch.zeros(1, 1, 4, 6)
    bev[0, 0, 2, 3] = 1.0
    out = warp_bev(bev, shift_field(torch.tensor([[0.5, 0.0]]), 4, 6))
    # Cells 2 and 3 of row 2 both read halfway to their right neighbour's position.
    expect = torch.zeros_like(bev)
    expect[0, 0, 2, 2] = expect[0, 0, 2, 3] = 0.5
    torch.testing.assert_close(out, expect, atol=1e-5, rtol=0)


def test_offset_shape_is_checked():
    with pytest.raises(ValueError, match=r"offset must be \(B, 2, H, W\)"):
        warp_bev(torch.zeros(1, 3, 4, 4), torch.zeros(1, 2, 4, 5))


# ---------------------------------------------------------------- shift supervision
class FixedShift(GlobalAlign):
    """GlobalAlign whose training shift is a given constant instead of a random draw."""

    def __init__(self, shift: torch.Tensor, **kw):
        super().__init__(**kw)
        self.fixed = shift

    def random_shift(self, batch_size, device, dtype):
        return self.fixed.to(device, dtype).expand(batch_size, 2)


def constant_offset_net(ga: GlobalAlign, value: torch.Tensor) -> None:
    """Make the offset net output ``value`` (x, y) at every cell."""
    last = ga.offset_net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(value)


def test_predicting_the_shift_undoes_it_with_zero_loss():
    s = torch.tensor([2.0, -3.0])
    ga = FixedShift(s, camera_channels=3, lidar_channels=2, hidden_channels=4).train()
    cam = torch.rand(2, 3, 16, 16)
    constant_offset_net(ga, s)
    warped, offset, losses = ga(cam, torch.rand(2, 2, 16, 16))
    assert losses["loss_global_align"].item() == pytest.approx(0.0, abs=1e-6)
    # Content moved by +s (2 columns right, 3 rows up), then read back at +s: the original, except the
    # 3 top rows and 2 right columns, whose content was pushed off the grid by the shift.
    torch.testing.assert_close(warped[..., 3:, :-2], cam[..., 3:, :-2], atol=1e-5, rtol=0)
    assert warped[..., :3, :].abs().max() == 0 and warped[..., :, -2:].abs().max() == 0
    # An identity prediction costs mean(|s_x|, |s_y|) per cell, times the weight.
    ga.loss_weight = 0.5
    constant_offset_net(ga, torch.zeros(2))
    _, _, losses = ga(cam, torch.rand(2, 2, 16, 16))
    assert losses["loss_global_align"].item() == pytest.approx(0.5 * 2.5, rel=1e-5)


def test_the_training_shift_moves_the_camera_bev():
    s = torch.tensor([1.0, 2.0])
    ga = FixedShift(s, camera_channels=1, lidar_channels=1, hidden_channels=4).train()
    constant_offset_net(ga, torch.zeros(2))  # the warp is then the identity: we see the shifted input
    cam = torch.zeros(1, 1, 10, 10)
    cam[0, 0, 4, 3] = 1.0
    warped, _, _ = ga(cam, torch.zeros(1, 1, 10, 10))
    assert torch.nonzero(warped[0, 0] > 0.99).tolist() == [[6, 4]]  # (row 4 + 2, col 3 + 1)


def test_random_shift_range_and_eval_has_no_shift_or_loss():
    ga = GlobalAlign(2, 2, hidden_channels=4, max_shift_cells=2.5)
    s = ga.random_shift(4000, "cpu", torch.float32)
    assert s.shape == (4000, 2) and s.abs().max() <= 2.5 and s.abs().max() > 2.4 and abs(s.mean()) < 0.1

    def no_shift(*args):
        raise AssertionError("eval must not shift the camera BEV")

    ga.random_shift = no_shift
    ga.eval()
    cam = torch.rand(1, 2, 8, 8)
    warped, offset, losses = ga(cam, torch.rand(1, 2, 8, 8))
    assert losses == {} and offset.shape == (1, 2, 8, 8)
    torch.testing.assert_close(warped, warp_bev(cam, offset))


def test_global_align_arguments_are_checked():
    with pytest.raises(ValueError, match="max_shift_cells"):
        GlobalAlign(2, 2, max_shift_cells=9.0)
    with pytest.raises(ValueError, match="align_loss_weight"):
        GlobalAlign(2, 2, loss_weight=-1.0)


# ---------------------------------------------------------------- learning to undo a shift
def smooth_pattern(n: int, C: int, H: int, W: int, g: torch.Generator) -> torch.Tensor:
    """(n, C, H, W) random fields, Gaussian-blurred (sigma 1 cell) so that sub-cell shifts are meaningful."""
    x = torch.randn(n, C, H, W, generator=g)
    k = torch.exp(-(torch.arange(-3.0, 4.0) ** 2) / 2)
    k = (k / k.sum()).repeat(C, 1, 1, 1)
    x = F.conv2d(F.pad(x, (3, 3, 0, 0), mode="circular"), k.view(C, 1, 1, 7), groups=C)
    x = F.conv2d(F.pad(x, (0, 0, 3, 3), mode="circular"), k.view(C, 1, 7, 1), groups=C)
    return x / x.std()


def test_global_align_learns_to_recover_a_held_out_shift():
    """Camera BEV = a random pattern, LiDAR BEV = the same pattern unshifted. Training sees random shifts
    in [-2, 2] cells (a fresh pattern per step); the check uses shifts and patterns not seen in training."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny convs: one thread is faster on a shared CPU, and deterministic
    try:
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(0)
        C, H, W = 8, 24, 24
        ga = GlobalAlign(C, C, hidden_channels=16, max_shift_cells=2.0)
        steps = 400
        opt = torch.optim.Adam(ga.parameters(), lr=3e-3)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps)
        ga.train()
        for _ in range(steps):
            p = smooth_pattern(16, C, H, W, g)
            loss = ga(p, p)[2]["loss_global_align"]
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        ga.eval()
        for s in ([1.3, -1.6], [-1.2, 0.8]):
            p = smooth_pattern(8, C, H, W, g)
            st_ = torch.tensor(s)
            shifted = warp_bev(p, -shift_field(st_.expand(8, 2), H, W))
            with torch.no_grad():
                warped, offset, _ = ga(shifted, p)
            inner = (slice(None), slice(None), slice(6, -6), slice(6, -6))  # away from the zero-padded border
            err = (offset[inner].mean((0, 2, 3)) - st_).abs()
            assert (err < 0.5).all(), f"shift {s}: mean predicted offset off by {err.tolist()} cells"
            # The warp brings the camera BEV back onto the LiDAR BEV.
            before = (shifted - p)[inner].abs().mean()
            after = (warped - p)[inner].abs().mean()
            assert after < 0.5 * before
    finally:
        torch.set_num_threads(threads)


# ---------------------------------------------------------------- the fusion module
def small_pair(k: int = 3, **fusion_kw):
    vt = GraphDepthLSSTransform(
        in_channels=16,
        out_channels=8,
        image_size=(H_IMG, W_IMG),
        feature_stride=8,
        xbound=(-24.0, 24.0, 1.5),
        ybound=(-24.0, 24.0, 1.5),
        dbound=(1.0, 31.0, 1.0),
        num_neighbours=k,
        depth_loss_weight=1.0,
    )
    fusion = GraphBEVFusion(
        camera_channels=8, lidar_channels=6, out_channels=12, offset_channels=8, **fusion_kw
    )
    return vt, fusion


def run_pair(vt, fusion, batch, feats, lidar):
    out = vt(feats, batch)
    fused = fusion(out.bev, lidar, batch)
    losses = {**out.losses, **fused.losses}
    return fused, losses


def test_every_parameter_gets_a_gradient():
    vt, fusion = small_pair()
    vt.train()
    fusion.train()
    batch = collate([make_sample(0, image_hw=(H_IMG, W_IMG), n_points=3000)])
    feats = torch.randn(1, 6, 16, 12, 20, requires_grad=True)
    lidar = torch.randn(1, 6, 32, 32, requires_grad=True)
    fused, losses = run_pair(vt, fusion, batch, feats, lidar)
    assert set(losses) == {"loss_depth", "loss_global_align"}
    (fused.bev.square().mean() + sum(losses.values())).backward()
    for name, p in [*vt.named_parameters(prefix="view_transform"), *fusion.named_parameters(prefix="fusion")]:
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"{name} has an all-zero gradient"


@pytest.mark.parametrize("case", ["empty", "off_image"])
def test_finite_with_no_usable_points(case):
    vt, fusion = small_pair()
    s = make_sample(0, image_hw=(H_IMG, W_IMG), n_points=50)
    if case == "empty":
        s.points = np.zeros((0, 5), dtype=np.float32)
    else:
        s.points[:, :3] = [0.0, 0.0, 40.0]  # straight above the rig: in no image
    batch = collate([s])
    for train in (True, False):
        vt.train(train)
        fusion.train(train)
        fused, losses = run_pair(vt, fusion, batch, torch.randn(1, 6, 16, 12, 20), torch.randn(1, 6, 32, 32))
        assert torch.isfinite(fused.bev).all()
        assert all(torch.isfinite(v) for v in losses.values())
        if not train:
            assert fused.viz["global_offset"].shape == (1, 2, 32, 32) and losses == {}


def test_global_align_off_is_plain_concat():
    _, fusion = small_pair(global_align=False)
    assert fusion.align is None and not any("align" in n for n, _ in fusion.named_parameters())
    ref = ConvFuser(14, 12)
    ref.load_state_dict(fusion.fuser.state_dict())
    cam, lidar = torch.randn(2, 8, 16, 16), torch.randn(2, 6, 16, 16)
    fusion.train()
    out = fusion(cam, lidar, None)
    assert out.losses == {}
    torch.testing.assert_close(out.bev, ref.train()(torch.cat([cam, lidar], 1)))


def test_mismatched_grids_fail_clearly():
    _, fusion = small_pair()
    with pytest.raises(ValueError, match="must share"):
        fusion(torch.randn(1, 8, 16, 16), torch.randn(1, 6, 32, 32), None)


# ---------------------------------------------------------------- config and the detector
def test_fusion_graphbev_selects_graph_lss_and_user_overrides_win():
    cfg = compose_config(["fusion=graphbev"])
    assert cfg.fusion._target_.endswith("GraphBEVFusion") and cfg.fusion.global_align is True
    assert cfg.view_transform._target_.endswith("GraphDepthLSSTransform")
    # GraphBEV's neighbour count is its own key; the top-level k is ContrastAlign's K (Table 8).
    assert cfg.view_transform.num_neighbours == 8 and "k" not in cfg.view_transform
    assert cfg.view_transform.out_channels == 32 and cfg.fusion.out_channels == 64  # the demo preset's sizes
    assert (
        compose_config(["fusion=graphbev", "view_transform.num_neighbours=4"]).view_transform.num_neighbours
        == 4
    )
    assert compose_config(["fusion=graphbev", "k=4"]).view_transform.num_neighbours == 8
    # LocalAlign off, or any other view transform, from the command line.
    assert compose_config(["fusion=graphbev", "view_transform=lss"]).view_transform._target_.endswith(
        ".LSSTransform"
    )
    cfg = compose_config(["fusion=graphbev", "view_transform=depth_lss"])
    assert cfg.view_transform._target_.endswith(".DepthLSSTransform")
    assert compose_config(["fusion=graphbev", "fusion.global_align=false"]).fusion.global_align is False


def test_graphbev_knobs():
    from contrastalign.engine.run import check_knobs, fusion_knobs

    cfg = compose_config(["fusion=graphbev"])
    # k is ContrastAlign's K alone; GraphBEV's neighbour count is view_transform.num_neighbours.
    assert fusion_knobs(cfg) == ()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(check_knobs(cfg, ["k=4"])) == 1
        assert len(check_knobs(cfg, ["tau=0.2"])) == 1
        assert check_knobs(cfg, ["view_transform.num_neighbours=4"]) == []


def test_builds_at_the_nuscenes_preset():
    from contrastalign.models.detector import build_detector

    cfg = compose_config(["fusion=graphbev", "preset=nuscenes", "view_transform=graph_lss"])
    model = build_detector(cfg)
    assert isinstance(model.view_transform, GraphDepthLSSTransform) and model.view_transform.k == 8
    assert model.view_transform.downsample == 2 and model.view_transform.out_channels == 80
    assert isinstance(model.fusion, GraphBEVFusion) and model.fusion.out_channels == 256


def test_nuscenes_preset_keeps_graph_lss_without_a_view_transform_override():
    cfg = compose_config(["fusion=graphbev", "preset=nuscenes"])
    assert cfg.view_transform._target_.endswith("GraphDepthLSSTransform")
    # ... and the preset alone keeps BEVFusion's DepthLSS.
    assert compose_config(["preset=nuscenes"]).view_transform._target_.endswith("DepthLSSTransform")


def test_one_training_step_of_the_demo_detector():
    from contrastalign.data.dataset import build_dataset
    from contrastalign.models.detector import build_detector

    torch.manual_seed(0)
    cfg = compose_config(["fusion=graphbev"])
    model = build_detector(cfg)
    assert isinstance(model.view_transform, GraphDepthLSSTransform)
    batch = collate([build_dataset(cfg, "train")[0]])
    model.train()
    losses = model(batch)
    assert "loss_global_align" in losses
    assert all(torch.isfinite(v) for v in losses.values()), {k: float(v) for k, v in losses.items()}
    sum(losses.values()).backward()
    offset_grad = model.fusion.align.offset_net[0].weight.grad
    assert offset_grad is not None and torch.isfinite(offset_grad).all()
    model.eval()
    with torch.no_grad():
        detections, aux = model(batch)
    assert len(detections) == 1 and aux["viz"]["global_offset"].shape[1] == 2
