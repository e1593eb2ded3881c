"""Pillar voxelisation against a brute-force Python loop over the points, in input order."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from contrastalign.models.lidar.voxelize import pillar_grid_shape, voxelize

PCR = [-4.0, -3.0, -2.0, 4.0, 3.0, 1.0]
PILLAR = [0.5, 0.75]


def brute_force(points, mask, pcr, pillar, max_points, max_pillars):
    """Reference: walk the points in input order, opening pillars as their first point arrives."""
    x0, y0, z0, x1, y1, z1 = (np.float32(v) for v in pcr)
    px, py = np.float32(pillar[0]), np.float32(pillar[1])
    nx, ny = int(round((pcr[3] - pcr[0]) / pillar[0])), int(round((pcr[4] - pcr[1]) / pillar[1]))
    coords, pillar_points = [], []
    for b in range(points.shape[0]):
        opened: dict[tuple[int, int], int] = {}
        for n in range(points.shape[1]):
            p = points[b, n].astype(np.float32)
            if not mask[b, n] or not np.all(np.isfinite(p)):
                continue
            col = int(np.floor((p[0] - x0) / px))
            row = int(np.floor((p[1] - y0) / py))
            if not (0 <= col < nx and 0 <= row < ny and z0 <= p[2] < z1):
                continue
            if (row, col) not in opened:
                if len(opened) == max_pillars:
                    continue
                opened[(row, col)] = len(coords)
                coords.append((b, row, col))
                pillar_points.append([])
            members = pillar_points[opened[(row, col)]]
            if len(members) < max_points:
                members.append(p)
    return coords, pillar_points


def assert_matches(points, mask, max_points, max_pillars, pcr=PCR, pillar=PILLAR):
    pil = voxelize(torch.from_numpy(points), torch.from_numpy(mask), pcr, pillar, max_points, max_pillars)
    coords, members = brute_force(points, mask, pcr, pillar, max_points, max_pillars)
    assert pil.coords.tolist() == [list(c) for c in coords]
    assert pil.num_points.tolist() == [len(m) for m in members]
    dense = pil.dense().numpy()
    assert dense.shape == (len(coords), max_points, points.shape[2])
    for i, m in enumerate(members):
        np.testing.assert_array_equal(dense[i, : len(m)], np.stack(m))
        assert not dense[i, len(m) :].any()
    # The flat layout is sorted by pillar, then by input order.
    assert torch.all(pil.point_pillar[1:] >= pil.point_pillar[:-1])
    return pil


def random_cloud(rng, B, N, spread=5.0):
    pts = np.zeros((B, N, 5), np.float32)
    pts[..., 0] = rng.uniform(-spread, spread, (B, N))
    pts[..., 1] = rng.uniform(-spread, spread, (B, N))
    pts[..., 2] = rng.uniform(-3, 2, (B, N))
    pts[..., 3] = rng.uniform(0, 255, (B, N))
    pts[..., 4] = rng.integers(0, 32, (B, N))
    return pts


def test_random_batch_with_truncation_and_out_of_range():
    rng = np.random.default_rng(0)
    pts = random_cloud(rng, 3, 600)
    mask = np.ones((3, 600), bool)
    mask[1, 400:] = False  # padding in the middle sample
    pil = assert_matches(pts, mask, max_points=3, max_pillars=40)
    assert pil.num_points.max() == 3  # truncation happened
    assert (pil.coords[:, 0] == 0).sum() == 40  # and the pillar limit too


def test_no_truncation_keeps_every_in_range_point():
    rng = np.random.default_rng(1)
    pts = random_cloud(rng, 2, 300)
    mask = np.ones((2, 300), bool)
    pil = assert_matches(pts, mask, max_points=300, max_pillars=10_000)
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    inside = (x >= -4) & (x < 4) & (y >= -3) & (y < 3) & (z >= -2) & (z < 1)
    assert int(pil.num_points.sum()) == int(inside.sum())


def test_boundaries_are_half_open():
    pts = np.zeros((1, 6, 5), np.float32)
    pts[0, :, :3] = [
        [-4.0, -3.0, -2.0],  # the minimum corner: kept, cell (0, 0)
        [4.0, 0.0, 0.0],  # x = x_max: dropped
        [0.0, 3.0, 0.0],  # y = y_max: dropped
        [0.0, 0.0, 1.0],  # z = z_max: dropped
        [3.999, 2.999, 0.999],  # just inside: last cell
        [0.0, 0.0, -2.0001],  # below z_min: dropped
    ]
    pil = assert_matches(pts, np.ones((1, 6), bool), 4, 100)
    assert pil.coords.tolist() == [[0, 0, 0], [0, 7, 15]]


def test_empty_clouds():
    pts = random_cloud(np.random.default_rng(2), 2, 50)
    pil = assert_matches(pts, np.zeros((2, 50), bool), 4, 10)
    assert pil.num_pillars == 0 and pil.points.shape == (0, 5) and pil.dense().shape == (0, 4, 5)
    # One empty sample among non-empty ones.
    mask = np.ones((2, 50), bool)
    mask[0] = False
    pil = assert_matches(pts, mask, 4, 10)
    assert set(pil.coords[:, 0].tolist()) <= {1}


def test_non_finite_points_are_dropped():
    pts = random_cloud(np.random.default_rng(3), 1, 20, spread=3.0)
    pts[0, 5, 0] = np.nan
    pts[0, 7, 3] = np.inf
    assert_matches(pts, np.ones((1, 20), bool), 8, 100)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    B=st.integers(1, 3),
    N=st.integers(1, 120),
    max_points=st.integers(1, 6),
    max_pillars=st.integers(1, 30),
)
def test_matches_brute_force_property(seed, B, N, max_points, max_pillars):
    rng = np.random.default_rng(seed)
    # A coarse lattice of positions makes shared pillars (and so truncation) common.
    pts = random_cloud(rng, B, N)
    pts[..., :2] = np.round(pts[..., :2] * 2) / 2 + 0.01
    mask = rng.random((B, N)) < 0.8
    assert_matches(pts, mask, max_points, max_pillars)


def test_real_nuscenes_cloud(nusc_mini2):
    path = sorted((nusc_mini2 / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))[0]
    pts = np.fromfile(path, dtype=np.float32).reshape(1, -1, 5)
    pcr, pillar = [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0], [0.6, 0.6]
    pil = assert_matches(pts, np.ones(pts.shape[:2], bool), 20, 8000, pcr, pillar)
    assert 1000 < pil.num_pillars <= 8000


def test_bad_inputs_name_the_problem():
    pts, mask = torch.zeros(1, 4, 5), torch.ones(1, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="points_mask must have shape"):
        voxelize(pts, mask[:, :2], PCR, PILLAR, 4, 4)
    with pytest.raises(ValueError, match="not a whole number of pillars"):
        voxelize(pts, mask, PCR, [0.7, 0.75], 4, 4)
    with pytest.raises(ValueError, match="max_points_per_pillar"):
        voxelize(pts, mask, PCR, PILLAR, 0, 4)
    assert pillar_grid_shape(PCR, PILLAR) == (8, 16)
