"""LiDAR and image edges (models/align/features.py) on hand-built inputs with known edges."""

from __future__ import annotations

import numpy as np
import pytest

from contrastalign.models.align.features import DEPTH, INTENSITY, grey, image_edges, lidar_edges

STEP = np.deg2rad(1 / 3)  # the HDL-32E-like ring sampling of the synthetic LiDAR


def _ring(ranges: np.ndarray, intensity: np.ndarray, ring: int = 3, elevation: float = 0.0) -> np.ndarray:
    az = np.arange(len(ranges)) * STEP
    d = np.stack(
        [np.cos(az) * np.cos(elevation), np.sin(az) * np.cos(elevation), np.full_like(az, np.sin(elevation))],
        1,
    )
    return np.c_[d * ranges[:, None], intensity, np.full(len(az), ring)]


def test_depth_edges_sit_on_the_silhouette_at_the_near_range():
    """A box at 5 m in front of a 10 m background, over columns 20..39: two silhouettes, each on
    the ray half-way between the last background and the first box return, at 5 m."""
    r = np.full(80, 10.0)
    r[20:40] = 5.0
    e = lidar_edges(_ring(r, np.full(80, 60.0)))
    d = e.points[e.kind == DEPTH]
    assert len(d) == 2 and not np.any(e.kind == INTENSITY)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 5.0, atol=1e-9)
    az = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    np.testing.assert_allclose(az, [19.5 * STEP, 39.5 * STEP], atol=1e-9)
    assert e.azimuth_step == pytest.approx(STEP)


def test_an_intensity_step_is_one_edge_at_the_midpoint():
    i = np.full(80, 40.0)
    i[50:] = 120.0
    pts = _ring(np.full(80, 8.0), i)
    e = lidar_edges(pts)
    assert len(e) == 1 and e.kind[0] == INTENSITY
    np.testing.assert_allclose(e.points[0], 0.5 * (pts[49, :3] + pts[50, :3]), atol=1e-9)


def test_a_single_bright_return_is_not_an_edge():
    """Reflectivity noise on one return (no persistent step) fires nothing."""
    i = np.full(80, 40.0)
    i[30] = 120.0
    assert len(lidar_edges(_ring(np.full(80, 8.0), i))) == 0


def test_returns_of_other_rings_are_not_neighbours():
    """Two rings at different ranges do not make a depth edge between them."""
    a = _ring(np.full(40, 5.0), np.full(40, 50.0), ring=0)
    b = _ring(np.full(40, 20.0), np.full(40, 50.0), ring=1, elevation=0.05)
    assert len(lidar_edges(np.r_[a, b])) == 0


def test_an_empty_or_malformed_cloud_has_no_edges():
    assert len(lidar_edges(np.zeros((0, 5)))) == 0
    assert len(lidar_edges(np.zeros((10, 3)))) == 0


@pytest.mark.parametrize("x0", [20.0, 20.3, 20.75])
def test_a_step_edge_is_found_to_a_tenth_of_a_pixel(x0):
    """A vertical step at x = x0 (integer coordinates at pixel centres), anti-aliased by the
    share of each pixel it covers."""
    H, W = 40, 48
    cols = np.arange(W)
    cover = np.clip(cols + 0.5 - x0, 0.0, 1.0)
    img = np.repeat((50 + 100 * cover)[None], H, 0)
    e = image_edges(img, blur=0.7, keep=0.05)
    inner = (e.y > 5) & (e.y < H - 5)
    assert inner.sum() >= H - 12
    assert np.mean(e.x[inner]) == pytest.approx(x0, abs=0.1)
    np.testing.assert_allclose(np.abs(e.nx[inner]), 1.0, atol=1e-6)
    # every pixel's nearest edge is on that line
    idx = e.lookup(np.array([3.0, 40.0]), np.array([20.0, 20.0]))
    assert np.all(idx >= 0) and np.allclose(e.x[idx], x0, atol=0.2)


def test_black_flat_and_nan_images_have_no_edges():
    assert len(image_edges(np.zeros((30, 40)), 0.7, 0.15)) == 0
    assert len(image_edges(np.full((30, 40), 128.0), 0.7, 0.15)) == 0
    nan = np.full((30, 40, 3), np.nan)
    assert len(image_edges(grey(nan), 0.7, 0.15)) == 0


def test_a_downsampled_table_reports_full_resolution_positions():
    H, W = 64, 96
    img = np.zeros((H, W))
    img[:, 50:] = 200.0
    full = image_edges(img, 0.7, 0.05)
    half = image_edges(img, 0.7, 0.05, factor=2)
    assert np.median(half.x) == pytest.approx(np.median(full.x), abs=0.3)
    assert half.cell == 2
