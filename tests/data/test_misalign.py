"""Misalignment corruptions: identity at zero, the presets' stds, seeding, sharing."""

from __future__ import annotations

import numpy as np
import pytest
from factories import make_sample
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.data.misalign import (
    Corrupt,
    NoiseSetting,
    parse_noise,
    perturb_cam2lidar,
)


def _rotvec(R):
    """Log map of a rotation matrix (independent of the module's Rodrigues)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _deltas(setting, n_tokens=400):
    s = make_sample()
    rot, trans = [], []
    for i in range(n_tokens):
        out = perturb_cam2lidar(s.cam2lidar, setting, token=f"tok{i}")
        for c in range(6):
            if setting.rotation_mode == "entries":
                rot.append((out[c, :3, :3] - s.cam2lidar[c, :3, :3]).ravel())
            else:
                rot.append(_rotvec(out[c, :3, :3] @ s.cam2lidar[c, :3, :3].T))
            trans.append(out[c, :3, 3] - s.cam2lidar[c, :3, 3])
    return np.array(rot), np.array(trans)


@pytest.mark.parametrize("severity", [1, 3, 5])
@pytest.mark.parametrize("mode", ["entries", "rigid"])
def test_dong2023_empirical_std_matches(severity, mode):
    setting = NoiseSetting("spatial", "dong2023", severity=severity, rotation_mode=mode, seed=1)
    rot, trans = _deltas(setting)
    cr = [0.002, 0.004, 0.006, 0.008, 0.010][severity - 1] * 2
    ct = [0.02, 0.04, 0.06, 0.08, 0.10][severity - 1] * 2
    assert abs(rot.std() / cr - 1) < 0.10
    assert abs(trans.std() / ct - 1) < 0.10
    assert abs(rot.mean()) < 0.1 * cr and abs(trans.mean()) < 0.1 * ct


def test_graphbev_code_is_shared_across_cameras_and_10x():
    setting = parse_noise("spatial:graphbev_code")
    rot, trans = _deltas(setting, n_tokens=600)
    assert abs(rot.std() / 0.2 - 1) < 0.10
    assert abs(trans.std() / 0.2 - 1) < 0.10
    per_sample = rot.reshape(-1, 6, 9)
    np.testing.assert_allclose(per_sample, np.repeat(per_sample[:, :1], 6, axis=1))


def test_continuous_magnitudes_are_exact():
    setting = parse_noise("spatial:rot_deg=2.5,trans_m=0.3")
    s = make_sample()
    out = perturb_cam2lidar(s.cam2lidar, setting, "abc")
    for c in range(6):
        ang = np.rad2deg(np.linalg.norm(_rotvec(out[c, :3, :3] @ s.cam2lidar[c, :3, :3].T)))
        assert ang == pytest.approx(2.5, abs=1e-9)
        assert np.linalg.norm(out[c, :3, 3] - s.cam2lidar[c, :3, 3]) == pytest.approx(0.3, abs=1e-12)


@settings(max_examples=20, deadline=None)
@given(token=st.text(min_size=1, max_size=12), seed=st.integers(0, 2**31 - 1))
def test_zero_noise_is_identity(token, seed):
    s = make_sample()
    for spec in ("clean", "spatial:rot_deg=0,trans_m=0"):
        out = perturb_cam2lidar(s.cam2lidar, parse_noise(spec, seed=seed), token)
        np.testing.assert_array_equal(out, s.cam2lidar)


def test_same_seed_same_corruption_and_token_dependence():
    s = make_sample()
    a = perturb_cam2lidar(s.cam2lidar, parse_noise("spatial:dong2023:4", seed=7), "t1")
    b = perturb_cam2lidar(s.cam2lidar, parse_noise("spatial:dong2023:4", seed=7), "t1")
    c = perturb_cam2lidar(s.cam2lidar, parse_noise("spatial:dong2023:4", seed=8), "t1")
    d = perturb_cam2lidar(s.cam2lidar, parse_noise("spatial:dong2023:4", seed=7), "t2")
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)


def test_corrupt_changes_only_cam2lidar():
    class Src:
        split = "val"

        def __init__(self):
            self.s = make_sample()

        def __len__(self):
            return 1

        def __getitem__(self, i):
            return self.s

        def lagged(self, i, lag, modality):
            raise AssertionError("not temporal")

    src = Src()
    out = Corrupt(parse_noise("spatial:dong2023:5"))(src, 0)
    assert not np.allclose(out.cam2lidar, src.s.cam2lidar)
    np.testing.assert_array_equal(out.images, src.s.images)
    np.testing.assert_array_equal(out.points, src.s.points)
    np.testing.assert_array_equal(out.intrinsics, src.s.intrinsics)
    np.testing.assert_array_equal(out.boxes, src.s.boxes)


@pytest.mark.parametrize(
    "spec,name,lag",
    [
        ("clean", "clean", None),
        ("spatial:dong2023:2", "dong2023_s2", None),
        ("spatial:dong2023:2:rigid", "dong2023_s2_rigid", None),
        ("spatial:graphbev_code", "graphbev_code", None),
        ("temporal:3", "camera_lag_s3", 0.3),
        ("temporal:1:lidar", "lidar_lag_s1", 0.1),
        ("temporal:lag=0.25", "camera_lag_0.25s", 0.25),
    ],
)
def test_parse_names_and_lags(spec, name, lag):
    s = parse_noise(spec)
    assert s.name == name
    if lag is not None:
        assert s.lag == pytest.approx(lag)


@pytest.mark.parametrize(
    "spec", ["blurry", "spatial:dong2023:9", "spatial:foo", "temporal:", "clean:3", "temporal:2:radar"]
)
def test_bad_specs_fail_clearly(spec):
    with pytest.raises(ValueError, match="noise setting"):
        parse_noise(spec)


def test_random_training_misalignment_magnitudes_and_probability():
    from contrastalign.data.misalign import RandomMisalign

    class Src:
        split = "train"
        s = make_sample()

        def __getitem__(self, i):
            return self.s

        def lagged(self, i, lag, modality):
            assert modality == "camera" and 0 < lag <= 0.4
            return self.s.replace(images=np.zeros_like(self.s.images))

    rm = RandomMisalign(misalign_prob=0.5, rot_deg=3.0, trans_m=0.4, lag_prob=0.25, lag_max_s=0.4)
    assert rm.active
    changed = lagged = 0
    for i in range(400):
        out = rm(Src(), 0, np.random.default_rng(i))
        d = out.cam2lidar - Src.s.cam2lidar
        if np.abs(d).max() > 0:
            changed += 1
            ang = np.rad2deg(np.linalg.norm(_rotvec(out.cam2lidar[0, :3, :3] @ Src.s.cam2lidar[0, :3, :3].T)))
            assert ang <= 3.0 + 1e-9
            assert np.linalg.norm(d[0, :3, 3]) <= 0.4 + 1e-12
            np.testing.assert_allclose(d[:, :3, 3], np.repeat(d[:1, :3, 3], 6, 0))  # shared by cameras
        lagged += int(out.images.max() == 0)
    assert 0.42 < changed / 400 < 0.58
    assert 0.18 < lagged / 400 < 0.32
    assert not RandomMisalign().active
    with pytest.raises(ValueError, match="misalign_prob"):
        RandomMisalign(misalign_prob=1.5)
