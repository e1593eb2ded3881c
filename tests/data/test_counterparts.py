"""Camera counterparts: where the camera branch places each GT object under misalignment.

References: the pinhole projection itself (a counterpart lifted with the told calibration must
project to the pixel and depth at which the true camera saw the object), the synthetic world's
own ground truth at the lagged time, and the identity on clean data.
"""

from __future__ import annotations

import numpy as np
import pytest
from factories import make_sample
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.collate import collate
from contrastalign.data.misalign import Corrupt, RandomMisalign, camera_counterparts, parse_noise
from contrastalign.data.transforms import LidarAugParams, apply_lidar_aug, lidar_aug_matrix


def _pixel_depth(p, T, K):
    """(u, v, depth) of LiDAR-frame point p (3,) in the camera T (cam -> LiDAR) with K."""
    x = np.linalg.inv(T) @ np.r_[p, 1.0]
    uvd = K @ x[:3]
    return np.r_[uvd[:2] / uvd[2], uvd[2]]


def _facing_camera(p, T):
    """Brute force: the camera whose optical axis has the largest cosine with the ray to p."""
    best, cos_best = -1, -np.inf
    for c in range(len(T)):
        x = np.linalg.inv(T[c]) @ np.r_[p, 1.0]
        cos = x[2] / np.linalg.norm(x[:3])
        if cos > cos_best:
            best, cos_best = c, cos
    return best


def test_clean_counterparts_are_the_box_centres():
    s = make_sample(seed=3)
    assert s.counterparts is None
    np.testing.assert_array_equal(s.counterpart_centres, s.boxes[:, :3])
    b = collate([s])
    np.testing.assert_allclose(b.counterparts(0).numpy(), s.boxes[:, :3].astype(np.float32))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), preset=st.sampled_from(["spatial:graphbev_code", "spatial:dong2023:5"]))
def test_spatial_counterpart_projects_where_the_true_camera_saw_the_object(seed, preset):
    """Lifted with the told calibration, the counterpart is seen at the very pixel and depth at
    which the true camera saw the object: K inv(T_told) c == K inv(T_true) p."""
    s = make_sample(seed=seed % 50, token=f"t{seed}")
    out = Corrupt(parse_noise(preset))(_Source(s), 0)
    assert out.true_cam2lidar is not None
    np.testing.assert_array_equal(out.true_cam2lidar, s.cam2lidar)
    assert not np.allclose(out.cam2lidar, s.cam2lidar)
    for p, c in zip(s.boxes[:, :3], out.counterparts):
        cam = _facing_camera(p, s.cam2lidar)
        want = _pixel_depth(p, s.cam2lidar[cam], s.intrinsics[cam])
        got = _pixel_depth(c, out.cam2lidar[cam], s.intrinsics[cam])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-6)


def test_counterparts_follow_the_lidar_augmentation():
    """Augment after corrupting (the dataset's order) = corrupt in the augmented frame."""
    s = make_sample(seed=5)
    noisy = Corrupt(parse_noise("spatial:graphbev_code"))(_Source(s), 0)
    A = lidar_aug_matrix(LidarAugParams(rotation=0.4, scale=1.05, translation=(1.0, -2.0, 0.1), flip_y=True))
    aug = apply_lidar_aug(noisy, A)
    want = noisy.counterparts @ A[:3, :3].T + A[:3, 3]
    np.testing.assert_allclose(aug.counterparts, want, atol=1e-9)
    # The same counterparts computed directly in the augmented frame.
    direct = camera_counterparts(aug.boxes[:, :3], s.cam2lidar, noisy.cam2lidar, aug.lidar_aug)
    np.testing.assert_allclose(direct, aug.counterparts, atol=1e-6)


def test_random_misalign_records_counterparts_and_spans_zero():
    s = make_sample(seed=7)
    aug = RandomMisalign(misalign_prob=1.0, mode="graphbev_code", scale_max=1.0)
    shifts = []
    for i in range(200):
        out = aug(_Source(s), 0, np.random.default_rng(i))
        np.testing.assert_array_equal(out.true_cam2lidar, s.cam2lidar)
        shifts.append(np.linalg.norm(out.counterparts[:, :2] - s.boxes[:, :2], axis=1).mean())
    shifts = np.array(shifts)
    # The per-sample factor is uniform in [0, 1]: some samples barely move, others move metres.
    assert shifts.min() < 0.3 * np.median(shifts) and shifts.max() > 1.5 * np.median(shifts)
    with pytest.raises(ValueError, match="misalign_mode"):
        RandomMisalign(misalign_prob=1.0, mode="warp")


def test_composed_corruptions_move_on_from_the_told_calibration():
    """Two corruptions in a row: the counterpart is where the second told calibration puts
    what the true camera saw, and the true calibration stays the first one's truth (exact for
    objects whose facing camera the first corruption leaves unchanged)."""
    s = make_sample(seed=9, n_boxes=20)
    a = Corrupt(parse_noise("spatial:dong2023:5"))(_Source(s), 0)
    b = Corrupt(parse_noise("spatial:graphbev_code"))(_Source(a), 0)
    np.testing.assert_array_equal(b.true_cam2lidar, s.cam2lidar)
    direct = camera_counterparts(s.boxes[:, :3], s.cam2lidar, b.cam2lidar)
    same = [
        _facing_camera(p, s.cam2lidar) == _facing_camera(c, a.cam2lidar)
        for p, c in zip(s.boxes[:, :3], a.counterparts)
    ]
    assert sum(same) >= 15
    np.testing.assert_allclose(b.counterparts[same], direct[same], atol=1e-6)


class _Source:
    """A one-sample source (``Corrupt`` and ``RandomMisalign`` read ``source[index]``)."""

    split = "val"

    def __init__(self, sample):
        self.sample = sample

    def __len__(self):
        return 1

    def __getitem__(self, i):
        return self.sample

    def lagged(self, i, lag_s, modality):
        raise AssertionError("not used")


def test_lagged_camera_counterparts_are_the_objects_at_the_capture_time():
    """The world's own ground truth at t - lag, in the LiDAR frame of t - lag, matched by
    instance id, is where a lagged camera shows each keyframe object."""
    from contrastalign.config.world import WorldConfig
    from contrastalign.data.synthetic import SyntheticSource

    cfg = dict(
        seed=2, num_train=2, num_val=1, image_height=32, image_width=88, cache_dir=None, world=WorldConfig()
    )
    src = SyntheticSource(cfg, "train")
    lag = 0.3
    key, lagged = src[1], src.lagged(1, lag, "camera")
    assert key.counterparts is None and lagged.counterparts is not None
    scene = src.scene_of(1)
    t = scene.keyframe_time(src.locate(1)[1]) - lag
    gt = src.world.ground_truth(scene, t, scene.ego2global(t) @ src.world.rig.lidar2ego)
    by_id = dict(zip(gt.instance_ids.tolist(), gt.boxes[:, :3]))
    checked = 0
    for iid, c in zip(key.instance_ids.tolist(), lagged.counterparts):
        if iid in by_id:  # still within the world's radius at t - lag
            np.testing.assert_allclose(c, by_id[iid], atol=1e-9)
            checked += 1
    assert checked >= len(key.boxes) - 2 > 0
    # The ego and the objects moved: the counterparts are not the keyframe's centres.
    assert np.abs(lagged.counterparts - key.boxes[:, :3]).max() > 0.5
    # A lagged LiDAR leaves the camera where it was.
    assert src.lagged(1, lag, "lidar").counterparts is None
