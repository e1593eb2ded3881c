"""The correction parameterisation (models/align/params.py): a group action on calibrations,
checked by its defining identities on random rigid calibrations and corrections (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from contrastalign.geometry.transforms import so3_exp
from contrastalign.models.align.params import apply_correction, compose, correction_between, invert

finite = st.floats(-1.0, 1.0, allow_nan=False)
# Rotation vectors within 2.5 rad (below pi, where the axis-angle chart is one-to-one).
rotvec = arrays(np.float64, 3, elements=st.floats(-1.4, 1.4))
correction = arrays(np.float64, 6, elements=st.floats(-1.4, 1.4))


def _rigid(w: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(w)
    T[:3, 3] = t
    return T


@given(correction, correction, rotvec, arrays(np.float64, 3, elements=finite))
def test_compose_applies_one_then_the_other(a, b, w, t):
    T = _rigid(w, t)
    np.testing.assert_allclose(
        apply_correction(compose(b, a), T), apply_correction(b, apply_correction(a, T)), atol=1e-9
    )


@given(correction, rotvec, arrays(np.float64, 3, elements=finite))
def test_invert_undoes(a, w, t):
    T = _rigid(w, t)
    np.testing.assert_allclose(apply_correction(invert(a), apply_correction(a, T)), T, atol=1e-9)
    np.testing.assert_allclose(compose(invert(a), a), np.zeros(6), atol=1e-7)


@given(correction, rotvec, arrays(np.float64, 3, elements=finite))
def test_correction_between_recovers_the_correction(a, w, t):
    T = _rigid(w, t)
    b = correction_between(T, apply_correction(a, T))
    np.testing.assert_allclose(apply_correction(b, T), apply_correction(a, T), atol=1e-9)
    if np.linalg.norm(a[:3]) < np.pi - 1e-3:
        np.testing.assert_allclose(b, a, atol=1e-7)


def test_apply_is_what_the_rigid_corruption_does():
    """``apply_correction`` is the form of data/misalign.py's rigid perturbation: the rotation of
    the camera's axes in the LiDAR frame and an added translation (hand-computed case)."""
    T = _rigid(np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 2.0, 3.0]))
    out = apply_correction(np.array([0.0, 0.0, -np.pi / 2, 0.1, -0.2, 0.3]), T)
    np.testing.assert_allclose(out[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(out[:3, 3], [1.1, 1.8, 3.3], atol=1e-12)
