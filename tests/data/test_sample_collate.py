"""Sample validation names the field and the sample; collate pads and stacks correctly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import make_sample, project_lidar

from contrastalign.data.collate import collate
from contrastalign.data.sample import SampleError


def test_valid_sample_builds():
    s = make_sample()
    assert s.points.dtype == np.float32 and s.images.dtype == np.uint8
    assert s.image_size == (96, 160)


@pytest.mark.parametrize(
    "field,value,needle",
    [
        ("points", np.zeros((10, 4), np.float32), "'points' has shape (10, 4)"),
        ("points", np.full((3, 5), np.nan, np.float32), "non-finite rows"),
        ("images", np.zeros((5, 8, 8, 3), np.uint8), "'images' has shape"),
        ("boxes", np.zeros((2, 9)), "non-positive sizes"),
        ("labels", np.array([0]), "'labels' has length 1"),
    ],
)
def test_invalid_fields_are_named(field, value, needle):
    s = make_sample(n_boxes=2)
    with pytest.raises(SampleError) as e:
        s.replace(**{field: value})
    assert needle in str(e.value)
    assert "test-0" in str(e.value)


def test_singular_intrinsics_name_the_camera():
    s = make_sample()
    K = s.intrinsics.copy()
    K[3, 2] = 0.0  # camera 3 is CAM_BACK
    with pytest.raises(SampleError, match=r"'intrinsics' for CAM_BACK is not invertible"):
        s.replace(intrinsics=K)


def test_collate_pads_and_keeps_calibration():
    a, b = make_sample(seed=0, n_points=100), make_sample(seed=1, n_points=250)
    batch = collate([a, b])
    assert batch.points.shape == (2, 250, 5)
    assert batch.points_mask.sum(1).tolist() == [100, 250]
    assert torch.all(batch.points[0, 100:] == 0)
    assert batch.images.shape == (2, 6, 3, 96, 160)
    assert batch.images.max() <= 1.0
    # Channel order is RGB, pixel (row, col) preserved.
    assert torch.allclose(batch.images[1, 2, :, 5, 7] * 255, torch.from_numpy(b.images[2, 5, 7]).float())
    assert len(batch.gt_boxes) == 2 and batch.gt_boxes[1].shape == (6, 9)
    # The projection matrix of the Batch equals the independent NumPy projection.
    P = batch.lidar2image()[1, 3].double().numpy()
    p = np.c_[b.points[:50, :3], np.ones(50)] @ P.T
    uv = p[:, :2] / p[:, 2:3]
    ref, depth = project_lidar(b.points[:50, :3], b, 3)
    front = depth > 0.1
    np.testing.assert_allclose(uv[front], ref[front], rtol=1e-4, atol=1e-2)


def test_collate_rejects_mixed_sizes_and_empty():
    with pytest.raises(ValueError, match="empty"):
        collate([])
    with pytest.raises(ValueError, match="image size"):
        collate([make_sample(image_hw=(96, 160)), make_sample(image_hw=(64, 128))])
