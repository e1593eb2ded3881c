"""``align=contrastive`` (models/align/contrastive.py, engine/align_train.py): the InfoNCE loss
and the candidate score against hand-computed values, a few training steps that make the truth
score above a perturbed calibration, bad input kept as told with confidence 0, the weights file
read with ``weights_only`` and refused with a clear error, and a stage blind to the truth."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
import torch

from contrastalign.config.compose import ConfigError, compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import Corrupt, parse_noise
from contrastalign.engine.align_train import load_frames, save_weights, train_scorer
from contrastalign.models.align import AlignFrame, AlignmentWarning, build_aligner
from contrastalign.models.align.contrastive import (
    AlignWeightsError,
    ContrastiveAlign,
    ContrastiveAligner,
    ContrastiveScorer,
    info_nce,
    load_scorer,
    point_features,
)

SMALL = {"embed_dim": 8, "image_channels": 8, "point_hidden": 16}
# A quick search: the bad-input and truth tests need the pipeline, not its precision.
QUICK = {**SMALL, "max_points": 200, "camera_rotation_range_deg": 0.5, "translation_range_m": 0.2}


@pytest.fixture(scope="module")
def bench():
    cfg = compose_config(["preset=bench", "data.num_val=1", "data.num_train=2", "data.cache_dir=null"])
    return build_source(cfg.data, "val"), build_source(cfg.data, "train")


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """An untrained scorer's weights file (seeded)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "scorer.pt"
    save_weights(path, ContrastiveScorer(**SMALL), {"steps": 0})
    return path


@pytest.fixture(scope="module")
def aligner(weights):
    return ContrastiveAligner(weights=str(weights), **QUICK)


# ---------------------------------------------------------------------------- the pieces
def test_info_nce_is_the_hand_computed_value():
    scores = torch.tensor([[0.5, 0.2, 0.1], [0.0, 0.3, 0.3]])
    t = 0.1
    row0 = -math.log(math.exp(5) / (math.exp(5) + math.exp(2) + math.exp(1)))
    row1 = -math.log(math.exp(0) / (math.exp(0) + 2 * math.exp(3)))
    assert info_nce(scores, t).item() == pytest.approx((row0 + row1) / 2, rel=1e-6)


def test_the_score_is_the_mean_cosine_at_the_projections():
    """Points that project onto pixel centres sample the map exactly there; the reference is a
    loop over points with the pinhole model written out."""
    g = torch.Generator().manual_seed(0)
    D, h, w = 4, 10, 12
    fmap = torch.nn.functional.normalize(torch.randn(D, h, w, generator=g), dim=0)
    K = torch.tensor([[5.0, 0, 6], [0, 5.0, 5], [0, 0, 1]])
    pix = [(2, 3), (7, 1), (11, 9), (0, 0), (30, 4)]  # the last is outside the image
    z = torch.tensor([2.0, 4.0, 3.0, 6.0, 2.0])
    cam = torch.stack([(torch.tensor([u, v]) - K[:2, 2]) / 5.0 * zz for (u, v), zz in zip(pix, z)])
    cam = torch.cat([cam, z[:, None]], 1)  # (P, 3) camera frame
    R = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera -> LiDAR axes
    t = torch.tensor([1.0, 0.5, -0.2])
    points = cam @ R.T + t  # LiDAR frame
    pfeat = torch.nn.functional.normalize(torch.randn(len(pix), D, generator=g), dim=1)
    got = ContrastiveScorer.score(fmap, pfeat, points, R.T[None], t[None], K)
    ref = np.mean([float(fmap[:, v, u] @ pfeat[i]) for i, (u, v) in enumerate(pix[:4])])
    assert got.shape == (1,)
    assert got.item() == pytest.approx(ref, abs=1e-5)


def test_point_features_see_a_depth_step_along_a_ring():
    """One ring: a wall at 10 m, then a pole at 5 m over azimuths 10-12 of 0..20 (0.5 deg each).
    The pole's edge returns have a farther azimuth neighbour (+1 step feature); the wall's
    returns beside the pole a nearer one (-0.5)."""
    az = np.deg2rad(np.arange(21) * 0.5)
    r = np.where((np.arange(21) >= 10) & (np.arange(21) <= 12), 5.0, 10.0)
    pts = np.c_[r * np.cos(az), r * np.sin(az), np.zeros(21), np.full(21, 50.0), np.zeros(21)]
    xyz, f = point_features(pts)
    order = np.argsort(np.arctan2(xyz[:, 1], xyz[:, 0]))
    f = f[order]
    prev_jump, next_jump = f[:, 2], f[:, 3]
    assert prev_jump[10] == pytest.approx(1.0) and next_jump[12] == pytest.approx(1.0)
    assert next_jump[9] == pytest.approx(-0.5) and prev_jump[13] == pytest.approx(-0.5)
    assert np.all(prev_jump[1:9] == 0) and f[0, 8] == 1  # the first return has no left neighbour
    assert np.all(f[:, 10] == 1) and np.all(f[:, 11] == 1)  # one ring: no beam above or below


# ---------------------------------------------------------------------------- training
def _truth_gaps(scorer, frames, deg: float, draws: int = 4) -> np.ndarray:
    """Score at the truth minus score at the truth turned by ``deg`` about random axes, for
    every camera of ``frames`` and ``draws`` axes each."""
    rng = np.random.default_rng(1)
    gaps = []
    with torch.no_grad():
        for f in frames:
            fmaps = scorer.image(torch.from_numpy(f.grey[:, None]))
            pf = scorer.point(torch.from_numpy(f.feats))
            pts = torch.from_numpy(f.xyz)
            for c in range(6):
                T = f.truth[c]
                axes = rng.normal(size=(draws, 3))
                axes /= np.linalg.norm(axes, axis=1, keepdims=True)
                R = [T[:3, :3]] + [_rot(a * np.deg2rad(deg)) @ T[:3, :3] for a in axes]
                A = torch.from_numpy(np.linalg.inv(np.stack(R))).float()
                t = torch.from_numpy(np.stack([T[:3, 3]] * len(R))).float()
                K = torch.from_numpy(f.pixel_maps[c]).float()
                s = ContrastiveScorer.score(fmaps[c], pf, pts, A, t, K).numpy()
                gaps += list(s[0] - s[1:])
    return np.asarray(gaps)


def test_a_few_steps_put_the_truth_above_a_perturbed_calibration(bench):
    """Two bench frames, 100 steps: on their cameras the true calibration then scores above the
    calibration turned by 2 degrees (about 10 px at the bench size) in most draws, where the
    untrained scorer is at chance."""
    _, train = bench
    frames = load_frames(train, [0, 1])
    torch.manual_seed(0)
    before = _truth_gaps(ContrastiveScorer(**SMALL).eval(), frames, 2.0)
    scorer, record = train_scorer(
        frames,
        SMALL,
        0.1,
        steps=100,
        cameras=3,
        candidates=8,
        family=2,
        points=256,
        crop=(64, 128),
        lr=1e-2,
        log=lambda _: None,
    )
    assert record["steps"] == 100 and np.isfinite(record["final_loss"])
    after = _truth_gaps(scorer, frames, 2.0)
    assert np.mean(after > 0) >= 0.8, (np.mean(before > 0), np.mean(after > 0))
    assert np.mean(after) > max(np.mean(before), 0.0) + 0.02


def _rot(w):
    from contrastalign.geometry.transforms import so3_exp

    return so3_exp(np.asarray(w, dtype=np.float64))


# ---------------------------------------------------------------------------- bad input
def _estimate(aligner, frame, match):
    with pytest.warns(AlignmentWarning, match=match):
        return aligner.estimate(frame)


def _expect_told(est, cams):
    np.testing.assert_array_equal(est.cam2lidar[cams], est.told[cams])
    assert np.all(est.confidence[cams] == 0)
    assert not np.any(est.accepted[cams])


def test_an_empty_cloud_keeps_the_told_calibration(bench, aligner):
    s = Corrupt(parse_noise("spatial:dong2023:3"))(bench[0], 0)
    frame = AlignFrame.from_sample(s.replace(points=np.zeros((0, 5), np.float32)))
    _expect_told(_estimate(aligner, frame, "usable LiDAR points"), slice(None))


def test_a_camera_that_sees_no_point_keeps_its_told_calibration(bench, aligner):
    s = bench[0][0]
    T = s.cam2lidar[0]
    x = (s.points[:, :3].astype(np.float64) - T[:3, 3]) @ T[:3, :3]  # camera frame R^T (p - t)
    uv = x @ s.intrinsics[0].T
    with np.errstate(divide="ignore", invalid="ignore"):
        near = (
            (uv[:, 2] > 0)
            & (np.abs(uv[:, 0] / uv[:, 2] - 176) < 400)
            & (np.abs(uv[:, 1] / uv[:, 2] - 64) < 200)
        )
    frame = AlignFrame.from_sample(s.replace(points=s.points[~near]))
    _expect_told(_estimate(aligner, frame, "CAM_FRONT: 0 LiDAR points in view"), [0])


def test_black_nan_and_missing_images_keep_the_told_calibration(bench, aligner):
    s = Corrupt(parse_noise("spatial:dong2023:3"))(bench[0], 0)
    frame = AlignFrame.from_sample(s)
    frame.images = frame.images.astype(np.float64)
    frame.images[2] = 0.0
    frame.images[3] = np.nan
    frame.image_valid[4] = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = aligner.estimate(frame)
    text = "\n".join(str(w.message) for w in caught if issubclass(w.category, AlignmentWarning))
    assert "CAM_FRONT_LEFT: the image is black or flat" in text
    assert "CAM_BACK: the image has non-finite pixels" in text
    assert "CAM_BACK_LEFT: no image (missing)" in text
    _expect_told(est, [2, 3, 4])


# ---------------------------------------------------------------------------- weights
def test_a_missing_weights_file_says_how_to_train(tmp_path):
    with pytest.raises(AlignWeightsError, match="no file there.*tools/train_align.py"):
        ContrastiveAligner(weights=str(tmp_path / "nothing.pt"))


def test_a_broken_weights_file_is_refused(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(
        AlignWeightsError, match="not an align=contrastive weights file.*tools/train_align.py"
    ):
        load_scorer(bad)


class _Payload:
    """An object a weights file must not carry (unpickling it would run this module's code)."""


def test_weights_with_pickled_objects_are_not_executed(tmp_path):
    """``weights_only=True`` refuses a file that needs arbitrary unpickling."""
    evil = tmp_path / "evil.pt"
    torch.save({"arch": SMALL, "state_dict": {}, "train": _Payload()}, evil)
    with pytest.raises(AlignWeightsError, match="not an align=contrastive weights file"):
        load_scorer(evil)


def test_weights_of_other_sizes_are_refused(weights):
    with pytest.raises(AlignWeightsError, match="differs in \\['embed_dim'\\]"):
        ContrastiveAligner(weights=str(weights), **{**SMALL, "embed_dim": 16})


def test_the_weights_come_back_exactly(weights):
    scorer, record = load_scorer(weights, SMALL)
    torch.manual_seed(0)
    ref = ContrastiveScorer(**SMALL)
    for (k, a), (_, b) in zip(scorer.state_dict().items(), ref.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    assert record["train"] == {"steps": 0} and record["arch"] == SMALL


# ---------------------------------------------------------------------------- config and stage
def test_the_config_builds_the_stage_and_checks_its_ranges(weights):
    cfg = compose_config(
        ["align=contrastive", f"align.weights={weights}", *[f"align.{k}={v}" for k, v in QUICK.items()]]
    )
    stage = build_aligner(cfg.align)
    assert isinstance(stage, ContrastiveAlign) and stage.aligner.margin == pytest.approx(cfg.align.margin)
    with pytest.raises(ConfigError, match="align.margin"):
        compose_config(["align=contrastive", "align.margin=-1"])
    with pytest.raises(ConfigError, match="align.temperature"):
        compose_config(["align=contrastive", "align.temperature=0"])


def test_the_stage_reads_no_truth(bench, weights):
    """A batch whose recorded truth is NaN gives the same calibration, confidence and lag."""
    stage = ContrastiveAlign(weights=str(weights), **QUICK).eval()
    batch = collate([Corrupt(parse_noise("spatial:graphbev_code"))(bench[0], 0)])
    blind = dataclasses.replace(
        batch,
        true_cam2lidar=torch.full_like(batch.true_cam2lidar, float("nan")),
        true_cam_lag=torch.full_like(batch.true_cam_lag, float("nan")),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AlignmentWarning)
        out_a, a = stage(batch)
        out_b, b = stage(blind)
    torch.testing.assert_close(a.cam2lidar, b.cam2lidar, rtol=0, atol=0)
    torch.testing.assert_close(a.confidence, b.confidence, rtol=0, atol=0)
    torch.testing.assert_close(a.lag_s, b.lag_s, rtol=0, atol=0)
    torch.testing.assert_close(out_a.cam2lidar, a.cam2lidar)
    stage.train()
    out, aligned = stage(batch)
    assert out is batch and aligned is None  # off in training unless run_in_training
