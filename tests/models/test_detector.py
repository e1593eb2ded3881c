"""``FusionDetector`` end to end, for every fusion x head pair that has a config.

At the demo preset, on a collated batch of 2 augmented synthetic train samples: one training
forward + backward must reach every parameter with a finite gradient; the eval forward must return
one ``Detections`` per sample in the LiDAR frame and the BEV maps on the grid; a branch the fusion
does not use must be neither built nor run. Fusions (and heads) are discovered from
``conf/fusion/*.yaml`` (``conf/head/*.yaml``), so a fusion added later is tested without editing
this file.
"""

from __future__ import annotations

import dataclasses
import math
from importlib.resources import files

import pytest
import torch
from omegaconf import OmegaConf

from contrastalign.classes import CLASSES
from contrastalign.config.compose import compose_config
from contrastalign.data.collate import Batch, collate
from contrastalign.data.dataset import build_dataset
from contrastalign.geometry.grid import BEVGrid
from contrastalign.models.camera.depth_lss import DepthLSSTransform
from contrastalign.models.detector import build_detector

CONF = files("contrastalign.conf")
FUSIONS = sorted(
    p.name.removesuffix(".yaml") for p in (CONF / "fusion").iterdir() if p.name.endswith(".yaml")
)
HEADS = sorted(p.name.removesuffix(".yaml") for p in (CONF / "head").iterdir() if p.name.endswith(".yaml"))
PAIRS = [(f, h) for f in FUSIONS for h in HEADS]
# The full product for the training-step test costs ~90 s; the default suite keeps every fusion
# with the bench preset's head (TransFusion) and runs the CenterPoint pairs under `make test-slow`.
TRAIN_PAIRS = [
    pytest.param(f, h, marks=pytest.mark.slow) if h == "centerpoint" else pytest.param(f, h) for f, h in PAIRS
]
# An untrained head's centre offsets are a fraction of a cell; 2 cells of slack around the grid
# extent leaves room for the random initialisation while still catching a box in the wrong frame
# (e.g. rows and columns swapped on a non-square grid, or metres read as cells).
EXTENT_SLACK_CELLS = 2


def test_baseline_options_are_discovered():
    assert {"concat", "lidar_only", "camera_only"} <= set(FUSIONS), FUSIONS
    assert {"transfusion", "centerpoint"} <= set(HEADS), HEADS


def config(fusion: str, head: str):
    return compose_config([f"fusion={fusion}", f"head={head}"])


_BATCHES: dict[tuple[str, str], Batch] = {}


def _clone(value):
    if isinstance(value, torch.Tensor):
        return value.clone()
    if isinstance(value, list) and value and isinstance(value[0], torch.Tensor):
        return [t.clone() for t in value]
    return value


def batch_for(cfg, split: str) -> Batch:
    """Samples 0 and 1 of ``split`` (augmented for train), collated; cached by the data config,
    returned as fresh tensors so that no test sees another's in-place edits."""
    key = (OmegaConf.to_yaml(OmegaConf.masked_copy(cfg, ["data", "image", "seed"]), resolve=True), split)
    if key not in _BATCHES:
        dataset = build_dataset(cfg, split, train=split == "train")
        _BATCHES[key] = collate([dataset[0], dataset[1]])
    return Batch(**{f.name: _clone(getattr(_BATCHES[key], f.name)) for f in dataclasses.fields(Batch)})


def grid_of(cfg) -> BEVGrid:
    return BEVGrid.from_bounds(cfg.grid.xbound, cfg.grid.ybound)


def fusion_class(cfg):
    from hydra.utils import get_class

    return get_class(str(cfg.fusion._target_))


@pytest.mark.parametrize(("fusion", "head"), TRAIN_PAIRS)
def test_training_step_reaches_every_parameter(fusion, head):
    cfg = config(fusion, head)
    batch = batch_for(cfg, "train")
    assert batch.batch_size == 2
    torch.manual_seed(0)
    model = build_detector(cfg).train()
    losses = model(batch)
    assert isinstance(losses, dict) and losses, f"{fusion}+{head}: the training forward returned no losses"
    for name, value in losses.items():
        assert value.ndim == 0 and torch.isfinite(value), f"{fusion}+{head}: loss {name} = {value}"
    sum(losses.values()).backward()

    no_grad = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    non_finite = [
        n for n, p in model.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()
    ]
    assert not no_grad, f"{fusion}+{head}: {len(no_grad)} parameters got no gradient: {no_grad}"
    assert not non_finite, (
        f"{fusion}+{head}: {len(non_finite)} parameters got non-finite gradients: {non_finite}"
    )


@pytest.mark.parametrize(("fusion", "head"), PAIRS)
def test_eval_forward_outputs(fusion, head):
    cfg = config(fusion, head)
    batch = batch_for(cfg, "val")
    grid = grid_of(cfg)
    torch.manual_seed(0)
    model = build_detector(cfg).eval()
    with torch.no_grad():
        detections, aux = model(batch)

    assert len(detections) == batch.batch_size
    x_lo, x_hi = grid.xbound[0] - EXTENT_SLACK_CELLS * grid.dx, grid.xbound[1] + EXTENT_SLACK_CELLS * grid.dx
    y_lo, y_hi = grid.ybound[0] - EXTENT_SLACK_CELLS * grid.dy, grid.ybound[1] + EXTENT_SLACK_CELLS * grid.dy
    for i, det in enumerate(detections):
        m = det.boxes.shape[0]
        where = f"{fusion}+{head}, sample {i}"
        assert det.boxes.shape == (m, 9) and det.scores.shape == (m,) and det.labels.shape == (m,), where
        assert 0 < m <= int(cfg.head.max_boxes), f"{where}: {m} detections (max_boxes {cfg.head.max_boxes})"
        assert torch.isfinite(det.boxes).all(), f"{where}: non-finite boxes"
        assert ((det.scores >= 0) & (det.scores <= 1)).all(), f"{where}: scores outside [0, 1]"
        assert torch.all(det.scores[:-1] >= det.scores[1:]), f"{where}: detections not sorted by score"
        assert det.labels.dtype == torch.int64
        assert ((det.labels >= 0) & (det.labels < len(CLASSES))).all(), (
            f"{where}: labels {det.labels.unique()}"
        )
        x, y = det.boxes[:, 0], det.boxes[:, 1]
        assert ((x > x_lo) & (x < x_hi) & (y > y_lo) & (y < y_hi)).all(), (
            f"{where}: box centres outside the grid extent (x in [{x.min():.1f}, {x.max():.1f}], "
            f"y in [{y.min():.1f}, {y.max():.1f}]; grid {grid.xbound} x {grid.ybound})"
        )
        assert (det.boxes[:, 3:6] > 0).all(), f"{where}: non-positive box dimensions"
        assert (det.boxes[:, 6].abs() <= math.pi + 1e-6).all(), f"{where}: yaw outside [-pi, pi]"

    cls = fusion_class(cfg)
    # The maps every fusion returns, plus one per branch it runs; an unused branch has none.
    required = {"fused", "heatmap"} | ({"camera"} if cls.needs_camera else set())
    required |= {"lidar"} if cls.needs_lidar else set()
    absent = ({"camera"} if not cls.needs_camera else set()) | ({"lidar"} if not cls.needs_lidar else set())
    maps = {k for k, v in aux.items() if isinstance(v, torch.Tensor)}
    assert required <= maps and not (absent & maps), (
        f"{fusion}+{head}: aux BEV maps {sorted(maps)}; needs {sorted(required)}, must not have {sorted(absent)}"
    )
    for name in maps:
        bev = aux[name]
        assert bev.ndim == 4 and bev.shape[0] == batch.batch_size, (
            f"aux[{name!r}] has shape {tuple(bev.shape)}"
        )
        assert tuple(bev.shape[-2:]) == (grid.H, grid.W), (
            f"{fusion}+{head}: aux[{name!r}] is {tuple(bev.shape[-2:])}, the grid is {(grid.H, grid.W)}"
        )
        assert torch.isfinite(bev).all(), f"{fusion}+{head}: aux[{name!r}] is not finite"
    assert aux["heatmap"].shape[1] == len(CLASSES)
    assert ((aux["heatmap"] >= 0) & (aux["heatmap"] <= 1)).all(), "the heatmap is a probability map"
    assert aux["fused"].shape[1] == model.fusion.out_channels
    assert isinstance(aux.get("viz"), dict)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_unused_branch_is_neither_built_nor_run(fusion):
    cfg = config(fusion, "centerpoint")
    cls = fusion_class(cfg)
    if not cls.needs_lidar:
        # DepthLSS (the default view transform) reads the points in the camera branch; plain LSS
        # leaves them unused, so that poisoning them below tests that the LiDAR branch never runs.
        cfg = compose_config([f"fusion={fusion}", "head=centerpoint", "view_transform=lss"])
    torch.manual_seed(0)
    model = build_detector(cfg).eval()
    names = {n.split(".")[0] for n, _ in model.named_parameters()}
    assert (model.image_encoder is not None) == cls.needs_camera, (
        f"{fusion}: image encoder built = {cls.needs_camera}?"
    )
    assert (model.view_transform is not None) == cls.needs_camera
    assert (model.lidar_encoder is not None) == cls.needs_lidar, (
        f"{fusion}: LiDAR encoder built = {cls.needs_lidar}?"
    )
    assert ("image_encoder" in names) == cls.needs_camera and ("lidar_encoder" in names) == cls.needs_lidar

    # Poison the modality the fusion ignores: if any of it were read, NaN would reach the output.
    batch = batch_for(cfg, "val")
    with torch.no_grad():
        clean, _ = model(batch)
        if not cls.needs_camera:
            batch.images.fill_(float("nan"))
        if not cls.needs_lidar:
            assert not isinstance(model.view_transform, DepthLSSTransform)
            batch.points[..., :3] = float("nan")
        poisoned, _ = model(batch)
    for a, b in zip(clean, poisoned, strict=True):
        torch.testing.assert_close(a.boxes, b.boxes, rtol=0, atol=0)
        torch.testing.assert_close(a.scores, b.scores, rtol=0, atol=0)


def test_lidar_only_has_no_image_encoder():
    model = build_detector(config("lidar_only", "transfusion"))
    assert model.image_encoder is None and model.view_transform is None
    assert not any(n.startswith(("image_encoder.", "view_transform.")) for n, _ in model.named_parameters())
