"""ContrastAlign-local's pieces against independent references, and a controlled experiment in
which each sample's camera BEV is the LiDAR scene displaced by an unknown shift.

References: a brute-force enumeration of the offset grid, hand-computed soft labels, the oracle
forcing the attention onto the true counterpart, and the retrieval accuracy that the displaced
scene allows (the undisplaced candidate is right only where the shift is small).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.fusion.concat import drop_camera
from contrastalign.models.fusion.contrastalign_local import (
    ContrastAlignLocalFusion,
    identity_targets,
    offset_grid,
)
from contrastalign.models.fusion.instances import Proposals, sample_roi_features


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("radius,step", [(8.0, 1.6), (4.0, 0.8), (3.0, 1.0), (0.0, 1.0), (2.5, 2.0)])
def test_offset_grid_is_every_grid_point_in_the_disk(radius, step):
    got = offset_grid(radius, step).double()
    want = {
        (i * step, j * step)
        for i in range(-20, 21)
        for j in range(-20, 21)
        if math.hypot(i * step, j * step) <= radius + 1e-9
    }
    assert {(round(x, 6), round(y, 6)) for x, y in got.tolist()} == {
        (round(x, 6), round(y, 6)) for x, y in want
    }
    assert len(got) == len(want)
    assert got[0].abs().max() == 0  # the undisplaced location comes first
    assert torch.all(got.norm(dim=1)[1:] >= got.norm(dim=1)[:-1] - 1e-6)  # nearest first
    if (radius, step) == (8.0, 1.6):
        assert len(got) == 81
    with pytest.raises(ValueError, match="step > 0"):
        offset_grid(2.0, 0.0)


def test_identity_targets_hand_computed():
    cand = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]]).repeat(4, 1, 1)  # (4, 3, 2)
    target = torch.tensor([[1.2, 0.0], [0.0, 0.0], [30.0, 0.0], [1.0, 0.0]])
    has = torch.tensor([True, True, True, False])
    q = identity_targets(cand, target, has, sigma=0.0, reach=1.0)
    torch.testing.assert_close(q[0], torch.tensor([0.0, 1.0, 0.0, 0.0]))  # nearest: (1, 0)
    torch.testing.assert_close(q[1], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    torch.testing.assert_close(q[2], torch.tensor([0.0, 0.0, 0.0, 1.0]))  # out of reach: the null
    torch.testing.assert_close(q[3], torch.tensor([0.0, 0.0, 0.0, 1.0]))  # no object: the null
    sigma = 0.8
    q = identity_targets(cand[:1], target[:1], has[:1], sigma=sigma, reach=1.0)
    d = torch.tensor([1.2, 0.2, 1.8])
    w = torch.exp(-(d**2) / (2 * sigma**2))
    torch.testing.assert_close(q[0, :3], w / w.sum())
    assert q[0, 3] == 0 and torch.isclose(q.sum(), torch.tensor(1.0))


def test_camera_dropout_zeroes_whole_samples_in_training_only():
    torch.manual_seed(0)
    x = torch.ones(4000, 2, 3, 3)
    out = drop_camera(x, 0.25, training=True)
    per_sample = out.flatten(1).amax(1)
    assert set(per_sample.tolist()) <= {0.0, 1.0}
    assert abs(float((per_sample == 0).float().mean()) - 0.25) < 0.03
    assert drop_camera(x, 0.25, training=False) is x


GRID = BEVGrid.from_bounds([-24.0, 24.0, 0.4], [-24.0, 24.0, 0.4])


def _paint(bev, xy, feat, half=0.8):
    C, H, W = bev.shape
    for r in range(H):
        y = GRID.ybound[0] + (r + 0.5) * GRID.dy
        if abs(y - xy[1]) > half:
            continue
        for c in range(W):
            x = GRID.xbound[0] + (c + 0.5) * GRID.dx
            if abs(x - xy[0]) <= half:
                bev[:, r, c] = feat


def _scene(seed, C=8, n_obj=10, shift_range=(0.0, 5.0), mix=None):
    """LiDAR BEV with n_obj objects of random features; the camera BEV holds each object's
    features seen through another "modality" (a fixed linear map, plus noise) displaced by one
    shift per scene, plus camera-only distractors. Returns the BEVs, GT boxes and counterparts."""
    r = np.random.default_rng(seed)
    lidar, camera = np.zeros((C, GRID.H, GRID.W)), np.zeros((C, GRID.H, GRID.W))
    centres = []
    while len(centres) < n_obj:
        p = r.uniform(-14, 14, size=2)
        if all(np.linalg.norm(p - q) > 4.5 for q in centres):
            centres.append(p)
    ang = r.uniform(0, 2 * np.pi)
    shift = r.uniform(*shift_range) * np.array([np.cos(ang), np.sin(ang)])
    for p in centres:
        f = r.normal(size=C)
        _paint(lidar, p, f)
        _paint(camera, p + shift, mix @ f + 0.1 * r.normal(size=C))
    for _ in range(n_obj // 2):
        _paint(camera, r.uniform(-14, 14, size=2), r.normal(size=C))
    boxes = np.zeros((n_obj, 9))
    boxes[:, :2] = centres
    boxes[:, 3:6] = [1.6, 1.6, 1.5]
    cps = np.c_[np.asarray(centres) + shift, np.zeros(n_obj)]

    def t(a):
        return torch.tensor(np.asarray(a), dtype=torch.float32)

    cp = t(cps)
    batch = SimpleNamespace(gt_boxes=[t(boxes)], counterparts=lambda i: cp)
    return t(lidar)[None], t(camera)[None], t(boxes)[None], batch, float(np.linalg.norm(shift))


def _rois(boxes):
    n = boxes.shape[1]
    ones = torch.ones(1, n, dtype=torch.bool)
    return Proposals(boxes, torch.ones(1, n), torch.zeros(1, n, dtype=torch.long), ones, ones)


@pytest.mark.slow  # ~40 s: trains the two embeddings on a handful of displaced scenes
def test_controlled_retrieval_finds_the_displaced_counterpart(capsys):
    """The embeddings trained by ``identity_loss`` on scenes displaced by unknown shifts of 0 to
    5 m pick a candidate within 2 m of the true counterpart for >= 80 % of the objects of unseen
    scenes shifted by 2.5 to 5 m, where the undisplaced candidate (what concat's geometry
    assumes) is never right."""
    torch.manual_seed(3)
    C = 8
    mix = np.random.default_rng(0).normal(size=(C, C)) / math.sqrt(C)
    fusion = ContrastAlignLocalFusion(
        C,
        C,
        out_channels=16,
        xbound=GRID.xbound,
        ybound=GRID.ybound,
        temperature=0.1,
        search_radius=6.0,
        offset_step=0.8,
        label_sigma=0.4,
        embed_dim=32,
        embed_hidden=64,
        num_proposals=10,
    )
    params = [*fusion.embed_lidar.parameters(), *fusion.embed_camera.parameters(), fusion.null_embedding]
    opt = torch.optim.Adam(params, lr=3e-3)
    train = [_scene(s, C, mix=mix) for s in range(6)]
    for _ in range(60):
        for lbev, cbev, boxes, batch, _ in train:
            rois = _rois(boxes)
            cand = fusion.candidate_boxes(boxes)
            z_l = fusion.embed_lidar(sample_roi_features(lbev, boxes, fusion.grid))
            z_c, _ = fusion.candidate_features(cbev, cand)
            loss, stats = fusion.identity_loss(fusion.logits(z_l, z_c), cand[..., :2], rois, batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
    hits = base = total = 0
    with torch.no_grad():
        for seed in range(100, 106):
            lbev, cbev, boxes, batch, shift = _scene(seed, C, shift_range=(2.5, 5.0), mix=mix)
            cand = fusion.candidate_boxes(boxes)
            z_l = fusion.embed_lidar(sample_roi_features(lbev, boxes, fusion.grid))
            z_c, _ = fusion.candidate_features(cbev, cand)
            best = fusion.logits(z_l, z_c)[0, :, : fusion.num_candidates].argmax(1)
            picked = cand[0, torch.arange(len(best)), best, :2]
            truth = batch.counterparts(0)[:, :2]
            hits += int(((picked - truth).norm(dim=1) <= 2.0).sum())
            base += int(((boxes[0, :, :2] - truth).norm(dim=1) <= 2.0).sum())
            total += len(best)
    acc, zero = hits / total, base / total
    with capsys.disabled():
        print(f"\ncontrolled local retrieval: {acc:.2f} within 2 m; undisplaced candidate {zero:.2f}")
    assert acc >= 0.8
    assert zero == 0


def test_oracle_match_puts_all_weight_on_the_counterpart():
    """With ``oracle=match`` every anchor on a GT object attends only to a candidate at that
    object's counterpart; with ``candidate`` that candidate is there to be picked."""
    torch.manual_seed(0)
    C = 4
    mix = np.eye(C)
    lbev, cbev, boxes, batch, _ = _scene(7, C, n_obj=4, mix=mix)
    for mode in ("match", "candidate"):
        fusion = ContrastAlignLocalFusion(
            C,
            C,
            out_channels=8,
            xbound=GRID.xbound,
            ybound=GRID.ybound,
            num_proposals=8,
            embed_dim=8,
            embed_hidden=16,
            instance_channels=4,
            oracle=mode,
            score_threshold=0.0,
        ).eval()
        batch.gt_labels = [torch.zeros(4, dtype=torch.long)]
        with torch.no_grad():
            out = fusion(cbev, lbev, batch)
        (entry,) = out.viz["instances"]
        assert entry["candidate_xy"].shape[1] == fusion.num_candidates + 1
        truth = batch.counterparts(0)[:, :2].numpy()
        lxy = entry["lidar_boxes"][:, :2]
        d = np.linalg.norm(lxy[:, None] - boxes[0, :, :2].numpy()[None], axis=-1)
        on = d.min(1) <= fusion.assign_radius
        oracle_xy = entry["candidate_xy"][on, -1]
        np.testing.assert_allclose(oracle_xy, truth[d[on].argmin(1)], atol=1e-5)
        if mode == "match":
            assert (entry["match_slot"][on] == fusion.num_candidates).all()
            np.testing.assert_allclose(entry["similarity"][on], 1.0)
