"""ContrastAlign's pieces against independent references, edge cases, and a controlled retrieval
experiment in which the camera instances are displaced copies of the LiDAR instances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.affinity import rotate, translate
from shapely.geometry import box as shapely_box

from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.fusion.contrastalign import (
    info_nce,
    knn_negatives,
    positive_pairs,
    retrieve,
)
from contrastalign.models.fusion.instances import (
    RoIEmbedding,
    avg_pool_bev,
    conv_splat_instances,
    roi_sample_points,
    sample_roi_features,
    splat_instances,
)

GRID = BEVGrid.from_bounds([-8.0, 8.0, 0.5], [-6.0, 6.0, 0.5])  # 32 columns x 24 rows


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _poly(b):
    p = shapely_box(-b[3] / 2, -b[4] / 2, b[3] / 2, b[4] / 2)
    return translate(rotate(p, b[6], use_radians=True, origin=(0, 0)), b[0], b[1])


def _bilinear(bev, x, y):
    """Hand-written bilinear interpolation of a (C, H, W) map at metric (x, y), zero outside,
    with cell (i, j) centred at (x_min + (j + 0.5) dx, y_min + (i + 0.5) dy)."""
    C, H, W = bev.shape
    u = (x - GRID.xbound[0]) / GRID.dx - 0.5
    v = (y - GRID.ybound[0]) / GRID.dy - 0.5
    j0, i0 = math.floor(u), math.floor(v)
    out = np.zeros(C)
    for di in (0, 1):
        for dj in (0, 1):
            i, j = i0 + di, j0 + dj
            w = (1 - abs(u - j)) * (1 - abs(v - i))
            if 0 <= i < H and 0 <= j < W:
                out += w * bev[:, i, j]
    return out


def test_five_point_sampling_equals_hand_bilinear():
    rng = np.random.default_rng(0)
    bev = rng.normal(size=(3, GRID.H, GRID.W))
    boxes = np.array(
        [
            [0.3, -0.7, 0, 4.0, 2.0, 1.5, 0.4, 0, 0],
            [-5.1, 2.2, 0, 1.0, 0.6, 1.7, -2.0, 0, 0],
            [7.6, 5.5, 0, 3.0, 3.0, 1.0, 1.2, 0, 0],  # partly outside the grid
        ]
    )
    feats = sample_roi_features(torch.tensor(bev)[None], torch.tensor(boxes)[None], GRID)[0].numpy()
    assert feats.shape == (3, 5 * 3)
    for n, b in enumerate(boxes):
        c, s = math.cos(b[6]), math.sin(b[6])
        pts = [
            (b[0], b[1]),
            (b[0] + b[3] / 2 * c, b[1] + b[3] / 2 * s),
            (b[0] - b[3] / 2 * c, b[1] - b[3] / 2 * s),
            (b[0] - b[4] / 2 * s, b[1] + b[4] / 2 * c),
            (b[0] + b[4] / 2 * s, b[1] - b[4] / 2 * c),
        ]
        want = np.concatenate([_bilinear(bev, x, y) for x, y in pts])
        np.testing.assert_allclose(feats[n], want, atol=1e-9)
    # The sample points are the centre and the 4 edge midpoints of the box polygon.
    p = roi_sample_points(torch.tensor(boxes))[0].numpy()
    poly = _poly(boxes[0])
    for q in p[1:]:
        assert poly.exterior.distance(__import__("shapely").geometry.Point(q)) < 1e-9


def _random_boxes(rng, n, spread=10.0):
    b = np.zeros((n, 9))
    b[:, :2] = rng.uniform(-spread, spread, size=(n, 2))
    b[:, 3:6] = rng.uniform(0.5, 5.0, size=(n, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return b


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(0, 12),
    m=st.integers(0, 12),
    tau=st.sampled_from([0.05, 0.1, 0.2]),
)
def test_positive_pairs_equal_brute_force(seed, n, m, tau):
    rng = np.random.default_rng(seed)
    L, Cb = _random_boxes(rng, n, 4.0), _random_boxes(rng, m, 4.0)
    i, j, iou = positive_pairs(torch.tensor(L), torch.tensor(Cb), tau)
    want = []
    for a in range(n):
        ious = [
            _poly(L[a]).intersection(_poly(Cb[c])).area / _poly(L[a]).union(_poly(Cb[c])).area
            for c in range(m)
        ]
        if ious and max(ious) > tau:
            want.append((a, int(np.argmax(ious)), max(ious)))
    assert [(int(a), int(c)) for a, c in zip(i, j)] == [(a, c) for a, c, _ in want]
    np.testing.assert_allclose(iou.numpy(), [w[2] for w in want], atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 15), k=st.integers(1, 10))
def test_knn_negatives_equal_brute_force_sort(seed, m, k):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-10, 10, size=(m, 2))
    anchors = rng.integers(0, m, size=4)
    exclude = rng.uniform(size=(4, m)) < 0.2
    got = knn_negatives(torch.tensor(xy), torch.tensor(anchors), k, torch.tensor(exclude)).numpy()
    for p, a in enumerate(anchors):
        cands = [c for c in range(m) if c != a and not exclude[p, c]]
        cands.sort(key=lambda c: np.sum((xy[c] - xy[a]) ** 2))
        want = cands[:k] + [-1] * (k - len(cands[:k]))
        assert got[p].tolist() == want


def test_info_nce_equals_direct_formula():
    rng = np.random.default_rng(1)
    P, K, D, T = 3, 4, 5, 0.2
    zl, zp, zn = rng.normal(size=(P, D)), rng.normal(size=(P, D)), rng.normal(size=(P, K, D))
    valid = np.ones((P, K), bool)
    valid[2, 3] = False

    def cos(a, b):
        return a @ b / np.linalg.norm(a) / np.linalg.norm(b)

    std, eq10 = [], []
    for p in range(P):
        sp = math.exp(cos(zl[p], zp[p]) / T)
        sn = [math.exp(cos(zl[p], zn[p, q]) / T) for q in range(K) if valid[p, q]]
        std.append(-math.log(sp / (sp + sum(sn))))
        eq10.append(-math.log(sp / sum(sn)))
    t = [torch.tensor(x) for x in (zl, zp, zn, valid)]
    assert float(info_nce(*t, T, "infonce")) == pytest.approx(np.mean(std), rel=1e-9)
    assert float(info_nce(*t, T, "eq10")) == pytest.approx(np.mean(eq10), rel=1e-9)


def test_one_optimiser_step_raises_positive_over_negatives():
    torch.manual_seed(0)
    emb_l, emb_c = RoIEmbedding(20, 16, 32), RoIEmbedding(20, 16, 32)
    fl, fp, fn = torch.randn(6, 20), torch.randn(6, 20), torch.randn(6, 5, 20)
    valid = torch.ones(6, 5, dtype=torch.bool)

    def margin():
        with torch.no_grad():
            zl = torch.nn.functional.normalize(emb_l(fl), dim=-1)
            sp = (zl * torch.nn.functional.normalize(emb_c(fp), dim=-1)).sum(-1)
            sn = torch.einsum("pd,pkd->pk", zl, torch.nn.functional.normalize(emb_c(fn), dim=-1))
            return float((sp - sn.mean(1)).mean())

    opt = torch.optim.SGD([*emb_l.parameters(), *emb_c.parameters()], lr=0.5)
    before = margin()
    loss = info_nce(emb_l(fl), emb_c(fp), emb_c(fn), valid, 0.1)
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert margin() > before


@pytest.mark.parametrize("n,m", [(0, 0), (0, 3), (3, 0), (1, 1), (2, 3)])
def test_edge_cases_are_finite(n, m):
    rng = np.random.default_rng(n * 10 + m)
    L = torch.tensor(_random_boxes(rng, n), dtype=torch.float32)
    Cb = torch.tensor(_random_boxes(rng, m), dtype=torch.float32) + 100.0  # far away: no positives
    i, j, _ = positive_pairs(L, Cb, 0.1)
    assert len(i) == 0
    neg = knn_negatives(Cb[:, :2], j, 8)
    assert neg.shape == (0, 8)
    z = torch.zeros(0, 4, requires_grad=True)
    loss = info_nce(z, z, torch.zeros(0, 8, 4), torch.zeros(0, 8, dtype=torch.bool), 0.1)
    assert torch.isfinite(loss) and float(loss.detach()) == 0.0
    loss.backward()
    match, sim, cand = retrieve(torch.randn(n, 4), torch.randn(m, 4), L[:, :2], Cb[:, :2], k=8, threshold=0.0)
    assert match.shape == (n,) and cand.shape == (n, 8)
    assert torch.all(sim.isfinite())
    assert torch.all(cand[:, m:] == -1)  # fewer than k neighbours: padded


def test_splat_equals_brute_force():
    rng = np.random.default_rng(3)
    boxes = torch.tensor(_random_boxes(rng, 4, 6.0), dtype=torch.float64)[None]
    values = torch.tensor(rng.normal(size=(1, 4, 2)))
    weights = torch.tensor([[1.0, 0.5, 0.0, 2.0]], dtype=torch.float64)
    got = splat_instances(values, boxes, weights, GRID, sigma_scale=0.5, radius_cells=3)[0].numpy()
    want = np.zeros((2, GRID.H, GRID.W))
    for n in range(4):
        b = boxes[0, n].numpy()
        ci = math.floor((b[0] - GRID.xbound[0]) / GRID.dx)
        ri = math.floor((b[1] - GRID.ybound[0]) / GRID.dy)
        for r in range(ri - 3, ri + 4):
            for c in range(ci - 3, ci + 4):
                if not (0 <= r < GRID.H and 0 <= c < GRID.W):
                    continue
                x = GRID.xbound[0] + (c + 0.5) * GRID.dx - b[0]
                y = GRID.ybound[0] + (r + 0.5) * GRID.dy - b[1]
                a = math.cos(b[6]) * x + math.sin(b[6]) * y
                s = -math.sin(b[6]) * x + math.cos(b[6]) * y
                sl, sw = max(0.25 * b[3], 0.25), max(0.25 * b[4], 0.25)
                want[:, r, c] += (
                    float(weights[0, n])
                    * math.exp(-0.5 * ((a / sl) ** 2 + (s / sw) ** 2))
                    * values[0, n].numpy()
                )
    np.testing.assert_allclose(got, want, atol=1e-10)


def _paint(bev, box, feat):
    """Write ``feat`` into the cells whose centre lies inside ``box`` (a BEV footprint)."""
    poly = _poly(box)
    from shapely.geometry import Point

    for r in range(bev.shape[1]):
        for c in range(bev.shape[2]):
            x = GRID2.xbound[0] + (c + 0.5) * GRID2.dx
            y = GRID2.ybound[0] + (r + 0.5) * GRID2.dy
            if poly.contains(Point(x, y)):
                bev[:, r, c] = feat


GRID2 = BEVGrid.from_bounds([-20.0, 20.0, 0.4], [-20.0, 20.0, 0.4])


@pytest.mark.slow  # trains two small models: ~80 s on 2 shared cores
def test_controlled_retrieval_beats_nearest_centre(capsys):
    """Camera instances are the LiDAR instances displaced by a known 2 m shift (and seen through
    another "modality": a fixed random linear map of the features, plus noise), with a camera-only
    distractor placed nearer to each LiDAR instance than its true match. A short InfoNCE training
    of the two embeddings (positives = true pairs, negatives = Eq. 9's K nearest) makes retrieval
    pick the right camera instance for >= 90% of LiDAR instances; nearest-centre cannot."""
    rng = np.random.default_rng(7)
    torch.manual_seed(7)
    C, n_obj, shift = 8, 24, np.array([2.0, 0.0])
    mix = rng.normal(size=(C, C)) / math.sqrt(C)

    def scene(seed):
        r = np.random.default_rng(seed)
        lidar = np.zeros((C, GRID2.H, GRID2.W))
        camera = np.zeros_like(lidar)
        lb, cb = [], []
        centres = []
        while len(centres) < n_obj:
            p = r.uniform(-16, 16, size=2)
            if all(np.linalg.norm(p - q) > 5.0 for q in centres):
                centres.append(p)
        for p in centres:
            b = np.array([p[0], p[1], 0, 2.0, 1.6, 1.5, r.uniform(-np.pi, np.pi), 0, 0])
            f = r.normal(size=C)
            _paint(lidar, b, f)
            cbox = b.copy()
            cbox[:2] += shift
            _paint(camera, cbox, mix @ f + 0.1 * r.normal(size=C))
            d = b.copy()
            d[:2] += np.array([0.0, 1.2])  # a distractor nearer than the true match
            _paint(camera, d, r.normal(size=C))
            lb.append(b)
            cb.extend([cbox, d])
        to = lambda a: torch.tensor(np.array(a), dtype=torch.float32)[None]  # noqa: E731
        return to(lidar)[0][None], to(camera)[0][None], to(lb), to(cb)

    emb_l, emb_c = RoIEmbedding(5 * C, 32, 64), RoIEmbedding(5 * C, 32, 64)
    opt = torch.optim.Adam([*emb_l.parameters(), *emb_c.parameters()], lr=3e-3)
    train = [scene(s) for s in range(4)]
    for _ in range(150):
        for lbev, cbev, lb, cb in train:
            fl = sample_roi_features(lbev, lb, GRID2)[0]
            fc = sample_roi_features(cbev, cb, GRID2)[0]
            pos = torch.arange(0, 2 * n_obj, 2)  # the true (shifted) match of LiDAR instance i
            neg = knn_negatives(cb[0, :, :2], pos, 8)
            zc = emb_c(fc)
            loss = info_nce(emb_l(fl), zc[pos], zc[neg.clamp(min=0)], neg >= 0, 0.1)
            opt.zero_grad()
            loss.backward()
            opt.step()
    lbev, cbev, lb, cb = scene(100)
    with torch.no_grad():
        zl = emb_l(sample_roi_features(lbev, lb, GRID2)[0])
        zc = emb_c(sample_roi_features(cbev, cb, GRID2)[0])
        match, _, _ = retrieve(zl, zc, lb[0, :, :2], cb[0, :, :2], k=8, threshold=-1.0)
    truth = torch.arange(0, 2 * n_obj, 2)
    acc = float((match == truth).float().mean())
    nearest = torch.cdist(lb[0, :, :2], cb[0, :, :2]).argmin(1)
    base = float((nearest == truth).float().mean())
    with capsys.disabled():
        print(f"\ncontrolled retrieval: contrastive {acc:.2f}, nearest-centre baseline {base:.2f}")
    assert acc >= 0.9
    assert base < 0.5


def _demo_batch(fusion, n=2, **over):
    from contrastalign.config.compose import compose_config
    from contrastalign.data.collate import collate
    from contrastalign.data.dataset import build_dataset
    from contrastalign.models.detector import build_detector

    cfg = compose_config([f"fusion={fusion}", *[f"{k}={v}" for k, v in over.items()]])
    ds = build_dataset(cfg, "train")
    torch.manual_seed(0)
    return build_detector(cfg), collate([ds[i] for i in range(n)])


@pytest.mark.parametrize(
    "fusion,over",
    [
        ("contrastalign", {}),
        ("instances_only", {}),
        ("contrastalign_local", {}),
        ("contrastalign_local", {"fusion.heatmap_features": "true", "fusion.camera_dropout": 0.5}),
    ],
)
def test_detector_every_parameter_gets_a_gradient(fusion, over):
    model, batch = _demo_batch(fusion, **over)
    model.train()
    losses = model(batch)
    assert all(torch.isfinite(v) for v in losses.values()), losses
    if fusion.startswith("contrastalign"):
        assert {"loss_align", "loss_lidar_instance_heatmap", "loss_camera_instance_bbox"} <= set(losses)
    sum(losses.values()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


@pytest.mark.parametrize("fusion", ["contrastalign", "contrastalign_local"])
@pytest.mark.parametrize("case", ["no_gt", "no_points", "far_camera"])
def test_contrastalign_degenerate_inputs_stay_finite(case, fusion):
    model, batch = _demo_batch(fusion)
    if case == "no_gt":
        batch.gt_boxes = [b[:0] for b in batch.gt_boxes]
        batch.gt_labels = [b[:0] for b in batch.gt_labels]
    elif case == "no_points":
        batch.points_mask[:] = False
        batch.points[:] = 0
    else:  # calibration so wrong that the camera BEV is empty
        batch.cam2lidar[..., :3, 3] += 1000.0
    model.train()
    losses = model(batch)
    assert all(torch.isfinite(v) for v in losses.values()), losses
    sum(losses.values()).backward()
    model.eval()
    with torch.no_grad():
        dets, aux = model(batch)
    assert all(torch.isfinite(d.boxes).all() and torch.isfinite(d.scores).all() for d in dets)
    inst = aux["viz"]["instances"]
    assert len(inst) == 2 and {
        "lidar_boxes",
        "camera_boxes",
        "candidate_xy",
        "match_slot",
        "similarity",
    } <= set(inst[0])


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 6), k=st.sampled_from([1, 3, 5]), r=st.integers(1, 4))
def test_conv_splat_equals_dense_conv_of_splat(seed, n, k, r):
    """The footprint-only convolution against the reference: conv2d of the dense splat."""
    rng = np.random.default_rng(seed)
    boxes = torch.tensor(_random_boxes(rng, n, 9.0), dtype=torch.float64).reshape(1, n, 9)
    # Some boxes near and beyond the border, where the window is clipped.
    if n:
        boxes[0, 0, :2] = torch.tensor([GRID.xbound[1] - 0.1, GRID.ybound[0] + 0.05], dtype=torch.float64)
    values = torch.tensor(rng.normal(size=(1, n, 3)))
    weights = torch.tensor(rng.uniform(0, 2, size=(1, n)))
    kernel = torch.tensor(rng.normal(size=(4, 3, k, k)))
    dense = torch.nn.functional.conv2d(
        splat_instances(values, boxes, weights, GRID, 0.5, r), kernel, padding=k // 2
    )
    got = conv_splat_instances(values, boxes, weights, GRID, kernel, 0.5, r)
    assert got.shape == dense.shape
    torch.testing.assert_close(got, dense, atol=1e-10, rtol=1e-10)


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_avg_pool_bev_equals_avg_pool2d(stride):
    x = torch.randn(2, 3, 17, 22, dtype=torch.float64, requires_grad=True)
    want = torch.nn.functional.avg_pool2d(x, stride)
    got = avg_pool_bev(x, stride)
    torch.testing.assert_close(got, want)
    g = torch.randn_like(want)
    (ga,) = torch.autograd.grad(want, x, g)
    (gb,) = torch.autograd.grad(got, x, g)
    torch.testing.assert_close(gb, ga)


@pytest.mark.parametrize("fusion", ["contrastalign", "instances_only", "contrastalign_local"])
def test_sparse_instance_conv_equals_dense(fusion):
    """``instance_conv=sparse`` (the default) and ``dense`` give the same fused BEV (to float
    rounding; detections could swap near-tied peaks, so the BEVs are compared)."""
    model, batch = _demo_batch(fusion)
    dense, _ = _demo_batch(fusion, **{"fusion.instance_conv": "dense"})
    dense.load_state_dict(model.state_dict())
    bevs = []
    for m in (model, dense):
        m.eval()
        m.fusion.register_forward_hook(lambda mod, args, out: bevs.append(out.bev))
        with torch.no_grad():
            m(batch)
    assert bevs[0].abs().max() > 0
    torch.testing.assert_close(bevs[0], bevs[1], atol=1e-4, rtol=1e-4)
