"""The untrained detector on the two real nuScenes keyframes of ``../shared/data/nuscenes-mini2``.

``data=nuscenes`` read through ``build_dataset(cfg, "val", train=False)`` (the test-time resize and
crop to the preset's image size), both keyframes in one batch, ``fusion=concat`` with each head:
at the default demo preset (fast) and at ``preset=nuscenes`` (Swin-T, DepthLSS, 256 x 704 images,
a 180 x 180 BEV; tens of seconds on a CPU, so marked slow). The weights are random, so the checks
are on form: one ``Detections`` per frame, finite boxes whose centres lie in the grid extent (the
LiDAR frame the grid is defined in), scores in [0, 1], valid labels, BEV maps on the grid, and
both sensors' features actually landing on the grid.
"""

from __future__ import annotations

import pytest
import torch

from contrastalign.classes import CLASSES
from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_dataset
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.detector import build_detector

TOKENS = ("ca9a282c9e77460f8360f564131a8af5", "fd8420396768425eabec9bdddf7e64b6")
# Untrained centre offsets are a fraction of a cell (see tests/models/test_detector.py).
EXTENT_SLACK_CELLS = 2
PRESETS = [
    pytest.param("demo", id="demo"),
    pytest.param("nuscenes", id="nuscenes", marks=pytest.mark.slow),
]


def real_config(root, preset: str, head: str):
    return compose_config(
        ["data=nuscenes", f"data.root={root}", f"preset={preset}", "fusion=concat", f"head={head}"]
    )


@pytest.fixture(scope="module")
def real_batches(nusc_mini2):
    """preset -> the collated batch of both keyframes (the data depends on the preset's image size)."""
    cache = {}

    def get(preset: str):
        if preset not in cache:
            cfg = real_config(nusc_mini2, preset, "transfusion")
            dataset = build_dataset(cfg, "val", train=False)
            assert len(dataset) == 2, f"nuscenes-mini2 should give 2 keyframes, got {len(dataset)}"
            cache[preset] = collate([dataset[0], dataset[1]])
        return cache[preset]

    return get


@pytest.mark.parametrize("head", ["transfusion", "centerpoint"])
@pytest.mark.parametrize("preset", PRESETS)
def test_untrained_forward_on_real_frames(nusc_mini2, real_batches, preset, head):
    cfg = real_config(nusc_mini2, preset, head)
    batch = real_batches(preset)
    grid = BEVGrid.from_bounds(cfg.grid.xbound, cfg.grid.ybound)
    assert [m["token"] for m in batch.meta] == list(TOKENS)
    assert batch.image_size == (cfg.image.height, cfg.image.width)
    assert bool(batch.image_valid.all()), "all 12 real images should load"

    torch.manual_seed(0)
    model = build_detector(cfg).eval()
    with torch.no_grad():
        detections, aux = model(batch)

    assert len(detections) == 2
    x_lo, x_hi = grid.xbound[0] - EXTENT_SLACK_CELLS * grid.dx, grid.xbound[1] + EXTENT_SLACK_CELLS * grid.dx
    y_lo, y_hi = grid.ybound[0] - EXTENT_SLACK_CELLS * grid.dy, grid.ybound[1] + EXTENT_SLACK_CELLS * grid.dy
    for token, det in zip(TOKENS, detections, strict=True):
        m = det.boxes.shape[0]
        where = f"{preset}/{head}, sample {token}"
        assert det.boxes.shape == (m, 9) and det.scores.shape == (m,) and det.labels.shape == (m,), where
        assert 0 < m <= int(cfg.head.max_boxes), f"{where}: {m} detections"
        assert torch.isfinite(det.boxes).all(), f"{where}: non-finite boxes"
        assert ((det.scores >= 0) & (det.scores <= 1)).all(), f"{where}: scores outside [0, 1]"
        assert ((det.labels >= 0) & (det.labels < len(CLASSES))).all(), (
            f"{where}: labels {det.labels.unique()}"
        )
        x, y = det.boxes[:, 0], det.boxes[:, 1]
        assert ((x > x_lo) & (x < x_hi) & (y > y_lo) & (y < y_hi)).all(), (
            f"{where}: box centres outside the grid extent {grid.xbound} x {grid.ybound} "
            f"(x in [{x.min():.1f}, {x.max():.1f}], y in [{y.min():.1f}, {y.max():.1f}])"
        )
        assert (det.boxes[:, 3:6] > 0).all(), f"{where}: non-positive box dimensions"

    for name in ("camera", "lidar", "fused", "heatmap"):
        bev = aux[name]
        assert tuple(bev.shape[-2:]) == (grid.H, grid.W) and bev.shape[0] == 2, (
            f"aux[{name!r}]: {tuple(bev.shape)}"
        )
        assert torch.isfinite(bev).all(), f"{preset}/{head}: aux[{name!r}] is not finite"
    # Real calibration must put both sensors' features on the grid: a frame whose BEV is constant
    # over the cells would mean its points or frustums all fell outside the grid.
    for name in ("camera", "lidar"):
        spread = aux[name].flatten(2).std(dim=2)  # (B, C) over the cells
        assert (spread.amax(dim=1) > 0).all(), f"{preset}/{head}: the {name} BEV is constant over the grid"
