"""Augmentation keeps geometry consistent: boxes keep their points, and LiDAR points projected
through the augmented calibration land on the same image content as before."""

from __future__ import annotations

import numpy as np
import pytest
from factories import make_sample, project_lidar
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.config.data import AugmentConfig
from contrastalign.data.transforms import (
    ImageAugParams,
    LidarAugParams,
    SampleTransform,
    apply_image_aug,
    apply_lidar_aug,
    image_aug_matrices,
    lidar_aug_matrix,
)
from contrastalign.geometry.boxes import box_corners, points_in_boxes


def _inside_counts(sample):
    return points_in_boxes(sample.points, sample.boxes).sum(1)


@settings(max_examples=30, deadline=None)
@given(
    rot=st.floats(-np.pi, np.pi),
    scale=st.floats(0.8, 1.2),
    tx=st.floats(-2, 2),
    ty=st.floats(-2, 2),
    fx=st.booleans(),
    fy=st.booleans(),
)
def test_lidar_aug_keeps_points_inside_boxes(rot, scale, tx, ty, fx, fy):
    s = make_sample(seed=3)
    p = LidarAugParams(rotation=rot, scale=scale, translation=(tx, ty, 0.3), flip_x=fx, flip_y=fy)
    T = lidar_aug_matrix(p)
    a = apply_lidar_aug(s, T)
    # Margin-free counts can differ only for points exactly on a face (measure zero).
    np.testing.assert_array_equal(_inside_counts(a), _inside_counts(s))
    # Box corners move exactly like points (independent of transform_boxes' formula).
    c0 = box_corners(s.boxes).reshape(-1, 3)
    moved = (np.c_[c0, np.ones(len(c0))] @ T.T)[:, :3].reshape(-1, 8, 3)
    got = box_corners(a.boxes)
    # Corner order may permute under mirroring; compare as sets per box.
    for b in range(len(got)):
        d = np.linalg.norm(got[b][:, None] - moved[b][None], axis=-1)
        assert d.min(1).max() < 1e-6
    # Velocity transforms with the linear part.
    v = np.c_[s.boxes[:, 7:9], np.zeros(len(s.boxes))] @ T[:3, :3].T
    np.testing.assert_allclose(a.boxes[:, 7:9], v[:, :2], atol=1e-9)
    np.testing.assert_allclose(a.lidar_aug, T)


def _content_agreement(before, after, n_check=4000):
    """Fraction of LiDAR points whose pixel colour is the same before and after augmentation,
    among points well inside a colour block in the original image."""
    agree, total = 0, 0
    H, W = before.image_size
    Ha, Wa = after.image_size
    for cam in range(6):
        uv0, d0 = project_lidar(before.points[:n_check, :3], before, cam)
        uv1, d1 = project_lidar(after.points[:n_check, :3], after, cam)
        ok = (d0 > 0.5) & (d1 > 0.5)
        ok &= (uv0[:, 0] >= 0) & (uv0[:, 0] < W - 1) & (uv0[:, 1] >= 0) & (uv0[:, 1] < H - 1)
        ok &= (uv1[:, 0] >= 0) & (uv1[:, 0] < Wa - 1) & (uv1[:, 1] >= 0) & (uv1[:, 1] < Ha - 1)
        # Away from block edges (blocks are 16 px), so resampling cannot change the colour.
        frac = np.mod(uv0, 16)
        ok &= np.all((frac > 4) & (frac < 12), axis=1)
        i0 = np.round(uv0[ok]).astype(int)
        i1 = np.round(uv1[ok]).astype(int)
        c0 = before.images[cam][i0[:, 1], i0[:, 0]].astype(int)
        c1 = after.images[cam][i1[:, 1], i1[:, 0]].astype(int)
        agree += int((np.abs(c0 - c1).max(1) <= 12).sum())
        total += int(ok.sum())
    return agree / max(total, 1), total


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_augmented_projection_lands_on_same_content(seed):
    s = make_sample(seed=seed, image_hw=(96, 160), n_points=6000)
    aug = AugmentConfig(
        resize_lim=[0.8, 1.2],
        rot_lim_deg=[-5.4, 5.4],
        image_flip=True,
        bot_pct_lim=[0.0, 0.1],
    )
    t = SampleTransform((80, 144), train=True, augment=aug)
    a = t(s, np.random.default_rng(seed))
    assert a.images.shape == (6, 80, 144, 3)
    assert not np.allclose(a.lidar_aug, np.eye(4))
    frac, total = _content_agreement(s, a)
    assert total > 200
    assert frac > 0.97, f"only {frac:.3f} of {total} projected points kept their colour"


def test_a_wrong_image_matrix_would_be_caught():
    """The content test is sensitive: a flip not recorded in post_rot breaks agreement."""
    s = make_sample(seed=5, n_points=6000)
    p = ImageAugParams(resize=1.0, crop=(0, 0, 160, 96), flip=True, rotate_deg=0.0)
    imgs = np.stack([apply_image_aug(im, p) for im in s.images])
    wrong = s.replace(images=imgs)  # post_rot left at identity
    frac, _ = _content_agreement(s, wrong)
    assert frac < 0.6
    R, t = image_aug_matrices(p)
    right = s.replace(images=imgs, post_rot=np.stack([R] * 6), post_trans=np.stack([t] * 6))
    assert _content_agreement(s, right)[0] > 0.97


def test_image_matrices_hand_computed():
    # Resize by 0.5, crop 10 px from the left and 4 from the top, flip in a 100 px wide crop.
    p = ImageAugParams(resize=0.5, crop=(10, 4, 110, 54), flip=True, rotate_deg=0.0)
    R, t = image_aug_matrices(p)
    u, v = 60.0, 30.0
    out = R @ np.array([u, v, 1.0]) + t
    # resize -> (30, 15); crop -> (20, 11); flip across width 100 -> (80, 11).
    np.testing.assert_allclose(out[:2], [80.0, 11.0])
    # A 90° rotation about the centre of a 100 x 50 crop maps the centre to itself.
    p = ImageAugParams(resize=1.0, crop=(0, 0, 100, 50), flip=False, rotate_deg=90.0)
    R, t = image_aug_matrices(p)
    np.testing.assert_allclose((R @ [50.0, 25.0, 1.0] + t)[:2], [50.0, 25.0], atol=1e-9)
    # ... and a point right of the centre to above it (counter-clockwise on screen, v down).
    np.testing.assert_allclose((R @ [60.0, 25.0, 1.0] + t)[:2], [50.0, 15.0], atol=1e-9)


def test_test_transform_is_deterministic_and_identity_at_model_size():
    s = make_sample(seed=1)
    t = SampleTransform(s.image_size, train=False, augment=AugmentConfig())
    a = t(s, np.random.default_rng(0))
    np.testing.assert_array_equal(a.images, s.images)
    np.testing.assert_allclose(a.post_rot, s.post_rot)
    np.testing.assert_allclose(a.lidar_aug, np.eye(4))
    np.testing.assert_array_equal(a.points, s.points)
