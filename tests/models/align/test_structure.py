"""What the told calibration's structure says (models/align/structure.py), on the packaged
nuScenes rig with the benchmark's own corruptions (data/misalign.py)."""

from __future__ import annotations

import numpy as np
import pytest

from contrastalign.data.misalign import parse_noise, perturb_cam2lidar
from contrastalign.data.synthetic.rig import load_rig
from contrastalign.models.align.structure import classify_told, fit_shared_entries, nearest_rotation


@pytest.fixture(scope="module")
def rig():
    return load_rig().cam2lidar


@pytest.mark.parametrize("token", ["a", "b", "c", "d"])
def test_a_shared_entries_error_is_recovered_exactly(rig, token):
    """``graphbev_code``: one draw of 9 additive entries (std 0.2) shared by the six cameras is
    fixed by the six orthonormality conditions of each, even from float32 storage."""
    told = perturb_cam2lidar(rig, parse_noise("spatial:graphbev_code"), token).astype(np.float32)
    s = classify_told(told)
    assert s.kind == "shared_entries"
    np.testing.assert_allclose(s.rotations, rig[:, :3, :3], atol=2e-6)
    np.testing.assert_allclose(s.shared_error, told[0, :3, :3] - rig[0, :3, :3], atol=2e-6)


def test_per_camera_entries_are_told_apart_from_shared(rig):
    told = perturb_cam2lidar(rig, parse_noise("spatial:dong2023:3"), "tok")
    s = classify_told(told)
    assert s.kind == "entries"
    for R in s.rotations:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0


def test_nearest_rotation_removes_a_symmetric_error():
    """R (I + S) with S symmetric and small has polar factor R: the nearest rotation is R."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = nearest_rotation(rng.normal(size=(3, 3)))
        A = rng.normal(size=(3, 3)) * 0.05
        S = (A + A.T) / 2
        np.testing.assert_allclose(nearest_rotation(R @ (np.eye(3) + S)), R, atol=1e-12)


@pytest.mark.parametrize("spec", ["clean", "spatial:graphbev_code:rigid", "spatial:rot_deg=2,trans_m=0.1"])
def test_rigid_calibrations_say_nothing(rig, spec):
    told = perturb_cam2lidar(rig, parse_noise(spec), "tok").astype(np.float32)
    s = classify_told(told)
    assert s.kind == "rigid"
    np.testing.assert_array_equal(s.rotations, told[:, :3, :3].astype(np.float64))


def test_a_reflection_is_no_solution():
    """Reflections (det -1) meet the orthonormality conditions too; the fit must not report
    them as a recovered calibration."""
    a = (0.0, 1.0, 2.0)
    Rz = np.array([[[np.cos(x), -np.sin(x), 0], [np.sin(x), np.cos(x), 0], [0, 0, 1]] for x in a])
    flipped = Rz.copy()
    flipped[:, 2, 2] = -1.0
    assert fit_shared_entries(Rz)[1] < 1e-9
    assert fit_shared_entries(flipped)[1] == float("inf")
