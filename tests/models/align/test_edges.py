"""``align=edges`` against known perturbations: synthetic bench frames corrupted by the
benchmark's own settings (data/misalign.py), whose true calibration is recorded, and the real
nuScenes keyframes with applied perturbations. The measure is ``misalign``'s: the pixels
between each LiDAR point projected with the estimate and with the truth."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from contrastalign.config.compose import compose_config
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import Corrupt, calibration_displacement, parse_noise
from contrastalign.engine.calib import true_calibration
from contrastalign.models.align import AlignFrame, AlignmentWarning, EdgeAligner
from contrastalign.models.align.stage import NoAlign


@pytest.fixture(scope="module")
def bench():
    cfg = compose_config(["preset=bench", "data.num_val=2", "data.cache_dir=null"])
    return build_source(cfg.data, "val")


@pytest.fixture(scope="module")
def aligner():
    return EdgeAligner()


def _estimate(aligner, sample):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AlignmentWarning)
        return aligner.estimate(AlignFrame.from_sample(sample))


def _median(sample, T):
    return float(np.median(calibration_displacement(sample, T, true_calibration(sample))))


@pytest.mark.parametrize("i", [0, 1])
def test_graphbev_code_is_recovered_to_a_pixel(bench, aligner, i):
    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench, i)
    before = _median(s, s.cam2lidar)
    est = _estimate(aligner, s)
    assert est.structure == "shared_entries"
    assert before > 20
    assert _median(s, est.cam2lidar) < 1.0


def test_a_camera_lag_is_found_and_undone(bench, aligner):
    s = bench.lagged(0, 0.3, "camera")
    est = _estimate(aligner, s)
    assert est.lag_s == pytest.approx(0.3, abs=0.02)
    assert _median(s, s.cam2lidar) > 10
    assert _median(s, est.cam2lidar) < 1.0


def test_per_camera_rotations_are_reduced(bench, aligner):
    s = Corrupt(parse_noise("spatial:rot_deg=1,trans_m=0"))(bench, 0)
    est = _estimate(aligner, s)
    assert _median(s, est.cam2lidar) < 0.5 * _median(s, s.cam2lidar)


@pytest.mark.parametrize("i", [0, 1])
def test_a_clean_frame_is_left_within_half_a_pixel(bench, aligner, i):
    s = bench[i]
    est = _estimate(aligner, s)
    d = calibration_displacement(s, est.cam2lidar, s.cam2lidar)
    assert np.percentile(d, 99) <= 0.5
    assert est.lag_s == 0.0


def test_the_estimate_reads_no_truth(bench, aligner):
    """The estimator's input has no field for the truth: a frame built from a sample whose
    recorded truth is NaN-free garbage gives the same estimate as the real one."""
    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench, 0)
    fake = s.replace(true_cam2lidar=np.tile(np.eye(4), (6, 1, 1)), true_cam_lag_s=np.full(6, 0.4))
    a, b = _estimate(aligner, s), _estimate(aligner, fake)
    np.testing.assert_array_equal(a.cam2lidar, b.cam2lidar)
    assert a.lag_s == b.lag_s


# ---------------------------------------------------------------------------- bad input
def _expect_told(est, cams):
    np.testing.assert_array_equal(est.cam2lidar[cams], est.told[cams])
    assert np.all(est.confidence[cams] == 0)


def test_an_empty_cloud_keeps_the_told_calibration(bench, aligner):
    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench, 0)
    frame = AlignFrame.from_sample(s.replace(points=np.zeros((0, 5), np.float32)))
    with pytest.warns(AlignmentWarning, match="LiDAR edge points"):
        est = aligner.estimate(frame)
    _expect_told(est, slice(None))


def test_a_camera_that_sees_no_point_keeps_its_told_calibration(bench, aligner):
    s = bench[0]
    T = s.cam2lidar[0]
    x = (s.points[:, :3].astype(np.float64) - T[:3, 3]) @ T[:3, :3]  # camera frame (R^T (p - t))
    uv = x @ s.intrinsics[0].T
    seen = (
        (uv[:, 2] > 0) & (np.abs(uv[:, 0] / uv[:, 2] - 176) < 260) & (np.abs(uv[:, 1] / uv[:, 2] - 64) < 150)
    )
    s = s.replace(points=s.points[~seen])
    with pytest.warns(AlignmentWarning, match="CAM_FRONT"):
        est = aligner.estimate(AlignFrame.from_sample(s))
    _expect_told(est, [0])


def test_a_black_night_image_keeps_its_told_calibration(bench, aligner):
    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench, 0)
    images = s.images.copy()
    images[2] = 0
    with pytest.warns(AlignmentWarning, match="CAM_FRONT_LEFT: the image has no edges"):
        est = aligner.estimate(AlignFrame.from_sample(s.replace(images=images)))
    _expect_told(est, [2])
    assert est.confidence[[0, 1, 3, 4, 5]].max() > 0  # the other cameras are still estimated


def test_a_nan_image_is_read_as_black(bench, aligner):
    s = bench[0]
    frame = AlignFrame.from_sample(s)
    frame.images = frame.images.astype(np.float64)
    frame.images[3] = np.nan
    with pytest.warns(AlignmentWarning, match="non-finite pixels"):
        est = aligner.estimate(frame)
    _expect_told(est, [3])


def test_a_missing_image_keeps_its_told_calibration(bench, aligner):
    s = bench[0]
    valid = s.image_valid.copy()
    valid[4] = False
    with pytest.warns(AlignmentWarning, match="CAM_BACK_LEFT: no image"):
        est = aligner.estimate(AlignFrame.from_sample(s.replace(image_valid=valid)))
    _expect_told(est, [4])


def test_no_align_returns_the_told_calibration(bench):
    s = Corrupt(parse_noise("spatial:graphbev_code"))(bench, 0)
    est = NoAlign().estimate(AlignFrame.from_sample(s))
    _expect_told(est, slice(None))


# ---------------------------------------------------------------------------- real keyframes
@pytest.fixture(scope="module")
def mini2(nusc_mini2):
    from contrastalign.data.nuscenes import NuScenesSource

    return NuScenesSource(nusc_mini2, "v1.0-mini")


@pytest.mark.parametrize("seed", [0, 1])
def test_real_keyframes_recover_from_graphbev_code(mini2, aligner, seed):
    """The told rotation is recovered from its structure and the shared translation from the
    images: at 900 x 1600, from hundreds of pixels to tens (docs/results.md has the measured
    numbers over 20 draws)."""
    s = Corrupt(parse_noise("spatial:graphbev_code", seed=seed))(mini2, 0)
    before = _median(s, s.cam2lidar)
    after = _median(s, _estimate(aligner, s).cam2lidar)
    assert before > 100
    assert after < 0.1 * before
