"""TransFusion and CenterPoint heads: peaks against brute force, finite losses (no GT, NaN
velocities), gradients everywhere, decoding of hand-set predictions, config instantiation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from factories import make_sample

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.heads.centerpoint import CenterPointHead
from contrastalign.models.heads.common import topk_peaks
from contrastalign.models.heads.transfusion import TransFusionHead

XB, YB = [-16.0, 16.0, 1.0], [-16.0, 16.0, 1.0]  # 32 x 32 cells
DECODER = dict(
    out_channels=[8, 16],
    layer_nums=[1, 1],
    layer_strides=[1, 2],
    fpn_out_channels=[8, 8],
    upsample_strides=[1, 2],
)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny convs run far faster on one thread than on two contended ones (the test machine has 2 cores)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def transfusion(decoder=DECODER, **kw):
    args = dict(
        decoder=decoder, hidden_channels=16, num_proposals=20, num_heads=2, ffn_channels=32, head_channels=8
    )
    args.update(kw)
    return TransFusionHead(6, XB, YB, **args)


def centerpoint(decoder=DECODER, **kw):
    return CenterPointHead(6, XB, YB, decoder=decoder, shared_channels=8, head_channels=8, **kw)


HEADS = {"transfusion": transfusion, "centerpoint": centerpoint}


def batch_with(boxes_per_sample):
    samples = [
        make_sample(seed=i, n_boxes=max(len(b), 1), n_points=200) for i, b in enumerate(boxes_per_sample)
    ]
    batch = collate(samples)
    batch.gt_boxes = [torch.tensor(b, dtype=torch.float32).reshape(-1, 9) for b in boxes_per_sample]
    batch.gt_labels = [torch.arange(len(b)) % 10 for b in boxes_per_sample]
    return batch


def brute_force_peaks(heatmap: np.ndarray, kernels: list[int]) -> set[tuple[int, int, int]]:
    C, H, W = heatmap.shape
    out = set()
    for c in range(C):
        r = kernels[c] // 2
        for i in range(H):
            for j in range(W):
                window = heatmap[c, max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1]
                if heatmap[c, i, j] >= window.max() and heatmap[c, i, j] > 0:
                    out.add((c, i, j))
    return out


@pytest.mark.parametrize("kernels", [[3, 3, 3], [3, 1, 5]])
def test_topk_peaks_equal_brute_force_local_maxima(kernels):
    rng = np.random.default_rng(0)
    hm = rng.random((2, 3, 9, 11)).astype(np.float32)
    for b in range(2):
        want = brute_force_peaks(hm[b], kernels)
        scores, classes, rows, cols = topk_peaks(torch.from_numpy(hm), len(want), kernels)
        got = set(zip(classes[b].tolist(), rows[b].tolist(), cols[b].tolist()))
        assert got == want
        assert torch.equal(scores[b], torch.from_numpy(hm[b])[classes[b], rows[b], cols[b]])
        assert torch.all(scores[b][1:] <= scores[b][:-1])
    # Asking for more than there are peaks fills with zero-score cells.
    scores, *_ = topk_peaks(torch.from_numpy(hm), 3 * 9 * 11 + 50, kernels)
    assert scores.shape == (2, 3 * 9 * 11) and (scores[0] == 0).sum() == 3 * 9 * 11 - len(
        brute_force_peaks(hm[0], kernels)
    )


def test_topk_peaks_rejects_even_kernels():
    with pytest.raises(ValueError, match="odd size"):
        topk_peaks(torch.zeros(1, 2, 4, 4), 3, [3, 2])


BOX_A = [1.3, -2.2, -0.5, 4.5, 2.0, 1.6, 0.3, 1.0, 0.5]
BOX_NAN = [-6.0, 5.0, -0.8, 0.7, 0.6, 1.7, 2.0, float("nan"), float("nan")]
BOX_OUT = [30.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]  # outside the grid: ignored


@pytest.mark.parametrize("name", HEADS)
@pytest.mark.parametrize(
    "boxes",
    [[[], []], [[BOX_A, BOX_NAN], [BOX_OUT]], [[BOX_NAN], [BOX_A, BOX_A, BOX_NAN]]],
    ids=["none", "nan-out", "dup"],
)
def test_losses_finite_and_every_parameter_gets_a_gradient(name, boxes):
    torch.manual_seed(0)
    head = HEADS[name]().train()
    batch = batch_with(boxes)
    bev = torch.randn(2, 6, 32, 32, requires_grad=True)
    preds = head(bev)
    assert preds["heatmap"].shape == (2, 10, 32, 32)
    assert 0 <= preds["heatmap"].min() and preds["heatmap"].max() <= 1
    losses = head.loss(preds, batch)
    expected = (
        {"loss_heatmap", "loss_cls", "loss_bbox"} if name == "transfusion" else {"loss_heatmap", "loss_bbox"}
    )
    assert set(losses) == expected
    assert all(torch.isfinite(v) and v.ndim == 0 for v in losses.values())
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing
    if any(boxes):
        # Every weight learns; a bias may see exactly cancelling L1 signs from two positives.
        zero = [n for n, p in head.named_parameters() if p.dim() > 1 and p.grad.abs().sum() == 0]
        assert not zero
        assert losses["loss_bbox"] > 0
    else:
        assert losses["loss_bbox"] == 0


def test_nan_velocity_only_masks_velocity():
    # The same box with and without velocity: the L1 differs by exactly the velocity terms.
    torch.manual_seed(0)
    head = centerpoint(decoder=None).eval()
    preds = head(torch.randn(1, 6, 32, 32))
    with_v = head.loss(preds, batch_with([[BOX_A]]))["loss_bbox"]
    no_v = head.loss(preds, batch_with([[BOX_A[:7] + [float("nan")] * 2]]))["loss_bbox"]
    # Cell of BOX_A: col = floor(1.3 + 16) = 17, row = floor(-2.2 + 16) = 13.
    vel_pred = preds["box_codes"][0, 8:, 13, 17]
    vel_l1 = 0.25 * 0.2 * (vel_pred - torch.tensor(BOX_A[7:])).abs().sum()
    torch.testing.assert_close(with_v - no_v, vel_l1)


def test_centerpoint_decodes_hand_set_predictions():
    head = centerpoint(decoder=None, score_threshold=0.05)
    grid = BEVGrid.from_bounds(XB, YB)
    heat = torch.zeros(1, 10, grid.H, grid.W)
    codes = torch.zeros(1, 10, grid.H, grid.W)
    # Box at (3.3, -1.7): continuous (col, row) = (19.3, 14.3): cell (19, 14), offset (-0.2, -0.2).
    heat[0, 7, 14, 19] = 0.9
    heat[0, 7, 14, 20] = 0.5  # a neighbour: suppressed by the 3x3 max-pool
    heat[0, 2, 3, 4] = 0.04  # below the threshold
    codes[0, :, 14, 19] = torch.tensor(
        [
            -0.2,
            -0.2,
            0.4,
            math.log(1.8),
            math.log(0.7),
            math.log(1.2),
            math.sin(-2.0),
            math.cos(-2.0),
            0.5,
            -0.25,
        ]
    )
    dets = head.decode({"heatmap": heat, "box_codes": codes})
    assert len(dets) == 1 and dets[0].boxes.shape == (1, 9)
    torch.testing.assert_close(
        dets[0].boxes[0], torch.tensor([3.3, -1.7, 0.4, 1.8, 0.7, 1.2, -2.0, 0.5, -0.25])
    )
    assert dets[0].labels.tolist() == [7] and dets[0].scores.tolist() == pytest.approx([0.9])


def test_transfusion_decodes_hand_set_predictions():
    head = transfusion(decoder=None, score_threshold=0.1)
    # Query 0 at cell (col 5, row 30) of class 3; query 1 scores too low.
    cells = torch.tensor([[[5, 30], [10, 10]]])
    preds = {
        "query_cells": cells,
        "query_labels": torch.tensor([[3, 1]]),
        "query_scores": torch.tensor([[0.8, 0.05]]),
        "cls_logits": torch.tensor([[[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0], [0.0] * 10]]),
        "box_codes": torch.tensor(
            [
                [
                    [0.25, -0.4, -1.0, math.log(10.0), math.log(2.5), math.log(3.0), 1.0, 0.0, 4.0, 0.0],
                    [0.0] * 10,
                ]
            ]
        ),
    }
    dets = head.decode(preds)
    # x = -16 + (5 + 0.5 + 0.25) * 1, y = -16 + (30 + 0.5 - 0.4) * 1; yaw = atan2(1, 0) = pi / 2.
    torch.testing.assert_close(
        dets[0].boxes, torch.tensor([[-10.25, 14.1, -1.0, 10.0, 2.5, 3.0, math.pi / 2, 4.0, 0.0]])
    )
    # Score = sigmoid(logit of the query's own class, not the larger class-9 logit) x heatmap score.
    assert dets[0].scores.tolist() == pytest.approx([0.8 / (1 + math.exp(-2.0))])
    assert dets[0].labels.tolist() == [3]


def test_transfusion_queries_are_heatmap_peaks():
    torch.manual_seed(1)
    head = transfusion(decoder=None, num_proposals=30).eval()
    preds = head(torch.randn(2, 6, 32, 32))
    kernels = [1 if c in (5, 8) else 3 for c in range(10)]  # pedestrian and traffic_cone unsuppressed
    assert head.peak_kernels == kernels
    hm = preds["heatmap"].numpy()
    for b in range(2):
        peaks = brute_force_peaks(hm[b], kernels)
        cols, rows = preds["query_cells"][b].T.tolist()
        labels = preds["query_labels"][b].tolist()
        chosen = set(zip(labels, rows, cols))
        assert chosen <= peaks and len(chosen) == 30
        best = sorted((hm[b][p] for p in peaks), reverse=True)[:30]
        np.testing.assert_allclose(preds["query_scores"][b].numpy(), best, rtol=1e-6)
    assert preds["cls_logits"].shape == (2, 30, 10) and preds["box_codes"].shape == (2, 30, 10)


def test_training_reduces_the_loss():
    # A few steps on one fixed batch: both heads must fit it (a smoke test of the wiring).
    batch = batch_with([[BOX_A, BOX_NAN]])
    for name, make in HEADS.items():
        torch.manual_seed(0)
        head = make(decoder=None).train()
        bev = torch.randn(1, 6, 32, 32)
        opt = torch.optim.Adam(head.parameters(), lr=3e-3)
        first = None
        for _ in range(25):
            loss = sum(head.loss(head(bev), batch).values())
            first = float(loss.detach()) if first is None else first
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert float(loss.detach()) < 0.6 * first, name


def test_wrong_bev_size_is_named():
    head = transfusion(decoder=None)
    with pytest.raises(ValueError, match="its grid .* is 32 x 32"):
        head(torch.zeros(1, 6, 16, 32))
    with pytest.raises(ValueError, match="unsuppressed_classes"):
        transfusion(unsuppressed_classes=["pedestrians"])


@pytest.mark.parametrize("name", ["transfusion", "centerpoint"])
def test_head_configs_instantiate(name):
    from hydra.utils import instantiate

    # preset=nuscenes keeps the head YAMLs' own (BEVFusion) sizes; the demo preset shrinks them.
    group = f"head={name}"
    cfg = compose_config(
        [
            group,
            "preset=nuscenes",
            "grid.xbound=[-16,16,1.0]",
            "grid.ybound=[-16,16,1.0]",
            "head.decoder.layer_nums=[1,1]",
        ]
    )
    head = instantiate(cfg.head, in_channels=6)
    assert head.decoder is not None and head.decoder.out_channels == 512
    assert head.grid.H == head.grid.W == 32
    head.eval()
    dets = head.decode(head(torch.randn(1, 6, 32, 32)))
    assert dets[0].boxes.shape[1] == 9
    cfg = compose_config([group, "head.decoder=null"])
    assert instantiate(cfg.head, in_channels=6).decoder is None


def test_real_nuscenes_boxes_with_nan_velocity(nusc_mini2):
    nuscenes = pytest.importorskip("contrastalign.data.nuscenes")
    sample = nuscenes.NuScenesSource(nusc_mini2, "v1.0-mini")[0]
    assert np.isnan(sample.boxes[:, 7:]).all()  # no prev/next annotations in mini2
    batch = collate([sample])
    xb = [-54.0, 54.0, 1.2]
    for head in (
        TransFusionHead(
            6, xb, xb, decoder=None, hidden_channels=16, num_heads=2, ffn_channels=32, head_channels=8
        ),
        CenterPointHead(6, xb, xb, decoder=None, shared_channels=8, head_channels=8),
    ):
        losses = head.loss(head(torch.randn(1, 6, 90, 90)), batch)
        assert all(torch.isfinite(v) for v in losses.values())
        assert losses["loss_bbox"] > 0


def test_bev_decoder_keeps_the_grid_and_checks_strides():
    from contrastalign.models.heads.bev_decoder import BEVDecoder, build_bev_decoder

    dec = BEVDecoder(6, **DECODER)
    out = dec(torch.randn(2, 6, 12, 20))
    assert out.shape == (2, 16, 12, 20) and dec.out_channels == 16
    # BEVFusion's defaults: 256 -> SECOND [128, 256] -> FPN [256, 256] = 512 channels.
    assert BEVDecoder(256).out_channels == 512
    with pytest.raises(ValueError, match=r"set upsample_strides\[1\] = 2"):
        BEVDecoder(6, **dict(DECODER, upsample_strides=[1, 1]))
    with pytest.raises(ValueError, match="not divisible by its stride 2"):
        dec(torch.randn(1, 6, 11, 20))
    with pytest.raises(TypeError, match="unknown key"):
        build_bev_decoder(6, dict(DECODER, layer_num=[1, 1]))
    with pytest.raises(ValueError, match="not divisible by the decoder's stride 4"):
        TransFusionHead(
            6, [-15, 15, 1.0], YB, decoder=dict(DECODER, layer_strides=[2, 2], upsample_strides=[2, 4])
        )
