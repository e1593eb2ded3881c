"""Rigid transforms, quaternions, yaw and projection against scipy, NumPy and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contrastalign.geometry.boxes import wrap_angle
from contrastalign.geometry.transforms import (
    check_invertible,
    invert_rigid,
    make_transform,
    matrix_to_quat,
    matrix_to_yaw,
    project_to_image,
    quat_to_matrix,
    quat_to_yaw,
    rotation_z,
    transform_points,
    yaw_to_quat,
)

SETTINGS = settings(max_examples=200, deadline=None)

coords = st.floats(-100, 100)
quats = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1).map(np.array)
yaws = st.floats(-50, 50)


def canonical(q: np.ndarray) -> np.ndarray:
    """q and -q are the same rotation; pick w >= 0 (and a fixed sign when w == 0)."""
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def scipy_wxyz(r: Rotation) -> np.ndarray:
    return canonical(r.as_quat()[..., [3, 0, 1, 2]])


@st.composite
def rigid(draw) -> np.ndarray:
    q = draw(quats)
    return make_transform(Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), [draw(coords) for _ in range(3)])


@SETTINGS
@given(q=quats)
def test_quat_to_matrix_matches_scipy(q):
    np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), atol=1e-12)


@SETTINGS
@given(q=quats)
def test_quat_matrix_round_trip(q):
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    back = matrix_to_quat(R)
    assert back[0] >= 0 and np.linalg.norm(back) == pytest.approx(1.0)
    # Equal up to the sign, which is only free when w == 0.
    q = canonical(q)
    np.testing.assert_allclose(back * np.sign(back @ q), q, atol=1e-9)


def test_matrix_to_quat_batched_and_half_turns():
    rots = Rotation.random(500, random_state=0)
    # Half turns (w = 0) exercise the branches that do not divide by w.
    axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, -1], [1, 1, 1]]
    half = Rotation.from_rotvec(np.pi * np.array(axes) / np.linalg.norm(axes, axis=1, keepdims=True))
    for r in (rots, half):
        q = matrix_to_quat(r.as_matrix())
        assert q.shape == (len(r), 4)
        # Compare as rotations: q and -q are equal when w == 0.
        np.testing.assert_allclose(quat_to_matrix(q), r.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(np.abs(q), np.abs(scipy_wxyz(r)), atol=1e-12)
    assert matrix_to_quat(np.eye(3)).tolist() == [1.0, 0.0, 0.0, 0.0]
    assert matrix_to_quat(np.zeros((0, 3, 3))).shape == (0, 4)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        matrix_to_quat(np.eye(4))


@SETTINGS
@given(yaw=yaws)
def test_yaw_quat_matrix_round_trips(yaw):
    q = yaw_to_quat(yaw)
    np.testing.assert_allclose(canonical(q), scipy_wxyz(Rotation.from_euler("z", yaw)), atol=1e-12)
    np.testing.assert_allclose(rotation_z(yaw), Rotation.from_euler("z", yaw).as_matrix(), atol=1e-12)
    expected = wrap_angle(yaw)
    assert wrap_angle(quat_to_yaw(q) - expected) == pytest.approx(0.0, abs=1e-9)
    assert wrap_angle(matrix_to_yaw(rotation_z(yaw)) - expected) == pytest.approx(0.0, abs=1e-9)


@SETTINGS
@given(q=quats)
def test_quat_to_yaw_is_heading_of_rotated_x_axis(q):
    # The devkit's quaternion_yaw: rotate (1, 0, 0), take atan2 of its xy projection.
    heading = Rotation.from_quat(q[[1, 2, 3, 0]]).apply([1.0, 0.0, 0.0])
    if math.hypot(heading[0], heading[1]) < 1e-6:
        return  # heading straight up or down: yaw undefined
    assert wrap_angle(quat_to_yaw(q) - math.atan2(heading[1], heading[0])) == pytest.approx(0.0, abs=1e-6)


def test_rotation_z_hand_values():
    np.testing.assert_allclose(rotation_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation_z(math.pi / 2) @ [0, 1, 0], [-1, 0, 0], atol=1e-15)
    assert rotation_z(np.array([0.1, 0.2, 0.3])).shape == (3, 3, 3)
    assert yaw_to_quat(np.zeros((2, 5))).shape == (2, 5, 4)


@SETTINGS
@given(T=rigid())
def test_invert_rigid_matches_numpy_inverse(T):
    np.testing.assert_allclose(invert_rigid(T), np.linalg.inv(T), atol=1e-9)
    np.testing.assert_allclose(invert_rigid(T) @ T, np.eye(4), atol=1e-9)


def test_invert_rigid_batched():
    rots = Rotation.random(8, random_state=1).as_matrix()
    T = np.stack([make_transform(r, t) for r, t in zip(rots, np.random.default_rng(0).normal(size=(8, 3)))])
    T = T.reshape(2, 4, 4, 4)
    np.testing.assert_allclose(invert_rigid(T), np.linalg.inv(T), atol=1e-12)


@SETTINGS
@given(T=rigid(), pts=st.lists(st.tuples(coords, coords, coords), min_size=1, max_size=8))
def test_transform_points_matches_homogeneous_product(T, pts):
    p = np.array(pts)
    ref = (T @ np.concatenate([p, np.ones((len(p), 1))], 1).T).T[:, :3]
    np.testing.assert_allclose(transform_points(T, p), ref, atol=1e-9)


def test_transform_points_keeps_float32_and_extra_columns_are_dropped():
    p = np.array([[1.0, 2.0, 3.0, 0.5, 7.0]], dtype=np.float32)
    out = transform_points(make_transform(np.eye(3), [1, 0, 0]), p)
    assert out.dtype == np.float32 and out.tolist() == [[2.0, 2.0, 3.0]]


def test_make_transform():
    T = make_transform(rotation_z(0.3), [1, 2, 3])
    assert T.shape == (4, 4) and T.dtype == np.float64
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])


def test_project_to_image_hand_computed():
    K = np.array([[1000.0, 0.0, 800.0], [0.0, 900.0, 450.0], [0.0, 0.0, 1.0]])
    # (1, -0.5, 10): u = 1000 * 1 / 10 + 800 = 900, v = 900 * -0.5 / 10 + 450 = 405.
    pts = np.array([[1.0, -0.5, 10.0], [0.0, 0.0, 5.0], [1.0, 1.0, -2.0], [1.0, 1.0, 0.0]])
    uv, depth = project_to_image(pts, K)
    np.testing.assert_allclose(uv[:2], [[900.0, 405.0], [800.0, 450.0]])
    np.testing.assert_array_equal(depth, [10.0, 5.0, -2.0, 0.0])
    assert np.isnan(uv[2:]).all()  # behind the camera and on the image plane


def test_check_invertible_names_what_failed():
    check_invertible(np.diag([1e-3, 1e-3, 1e-3]), "tiny but fine")
    with pytest.raises(ValueError, match="CAM_FRONT intrinsics is not invertible"):
        check_invertible(np.array([[1.0, 2.0], [2.0, 4.0]]), "CAM_FRONT intrinsics")
    with pytest.raises(ValueError, match="cam2lidar has non-finite entries"):
        check_invertible(np.array([[np.nan, 0.0], [0.0, 1.0]]), "cam2lidar")
