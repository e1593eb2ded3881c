"""Degenerate inputs reach every fusion: training losses, their gradients and evaluation outputs
stay finite.

Cases (tiny config of tests/engine/ca_run_helpers.TINY, a batch of 2 synthetic samples):
- proposals: zero, one, or all coincident peaks, wherever peaks are picked (TransFusion's query
  init, CenterPoint's decoding, L-/C-Instance proposals; ``topk_peaks`` is patched in each of
  those modules), and C-Instance proposals all outside the grid;
- an empty point cloud (the LiDAR BEV is then all zero);
- no GT boxes;
- a spatial misalignment so large (1 km) that the camera BEV is empty, through the real
  corruption (``data.misalign.Corrupt``).

``tests/models/test_contrastalign.py::test_contrastalign_degenerate_inputs_stay_finite`` and
``tests/models/test_graphbev.py::test_finite_with_no_usable_points`` cover parts of this for one
fusion each.
"""

from __future__ import annotations

import dataclasses
from importlib.resources import files

import pytest
import torch
from ca_run_helpers import TINY
from hydra.errors import InstantiationException

import contrastalign.models.fusion.instances as instances
import contrastalign.models.heads.centerpoint as centerpoint
import contrastalign.models.heads.transfusion as transfusion
from contrastalign.config.compose import ConfigError, compose_config
from contrastalign.data.collate import Batch, collate
from contrastalign.data.dataset import build_dataset
from contrastalign.data.misalign import Corrupt, parse_noise
from contrastalign.models.detector import build_detector

FUSIONS = sorted(
    p.name.removesuffix(".yaml")
    for p in files("contrastalign.conf").joinpath("fusion").iterdir()
    if p.name.endswith(".yaml")
)
INSTANCE_FUSIONS = ("contrastalign", "instances_only")

_BATCHES: dict[str, Batch] = {}


def _clone(batch: Batch) -> Batch:
    def c(v):
        if isinstance(v, torch.Tensor):
            return v.clone()
        if isinstance(v, list) and v and isinstance(v[0], torch.Tensor):
            return [t.clone() for t in v]
        return v

    return Batch(**{f.name: c(getattr(batch, f.name)) for f in dataclasses.fields(Batch)})


def _batch(kind: str = "train") -> Batch:
    """Synthetic samples 0 and 1 (``train``: augmented; ``far_camera``: val samples with every
    camera's cam2lidar moved 1 km by the misalignment corruption), built once, cloned per use."""
    if kind not in _BATCHES:
        cfg = compose_config(TINY)
        if kind == "train":
            ds = build_dataset(cfg, "train")
        else:
            ds = build_dataset(
                cfg, "val", train=False, corruption=Corrupt(parse_noise("spatial:trans_m=1000"))
            )
        _BATCHES[kind] = collate([ds[0], ds[1]])
    return _clone(_BATCHES[kind])


_MODELS: dict[tuple[str, str], torch.nn.Module] = {}


def _model(fusion: str, head: str = "transfusion"):
    """Built once per (fusion, head): only finiteness is checked, so the BatchNorm statistics
    that earlier tests moved do not matter."""
    if (fusion, head) not in _MODELS:
        torch.manual_seed(0)
        _MODELS[fusion, head] = build_detector(compose_config([*TINY, f"fusion={fusion}", f"head={head}"]))
    return _MODELS[fusion, head]


def _run(model, batch: Batch):
    """One training forward + backward, then an evaluation forward; asserts everything is finite
    and returns (losses, detections, aux)."""
    model.train()
    model.zero_grad(set_to_none=True)
    losses = model(batch)
    bad = {k: float(v.detach()) for k, v in losses.items() if v.ndim != 0 or not torch.isfinite(v)}
    assert not bad, f"non-finite losses: {bad}"
    sum(losses.values()).backward()
    bad_grads = [
        n for n, p in model.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()
    ]
    assert not bad_grads, f"non-finite gradients in {bad_grads[:5]}"
    model.eval()
    with torch.no_grad():
        dets, aux = model(batch)
    assert len(dets) == batch.batch_size
    for d in dets:
        assert torch.isfinite(d.boxes).all() and torch.isfinite(d.scores).all()
        assert ((d.scores >= 0) & (d.scores <= 1)).all()
    for name, bev in aux.items():
        if isinstance(bev, torch.Tensor):
            assert torch.isfinite(bev).all(), f"aux[{name!r}] is not finite"
    return losses, dets, aux


# ----------------------------------------------------------------------------- proposals
def _degenerate_peaks(case: str):
    """A ``topk_peaks`` that returns zero, one, or k copies of the best peak."""
    original = centerpoint.topk_peaks

    def peaks(heatmap, k, kernel=3):
        out = original(heatmap, k, kernel)
        if case == "zero":
            return tuple(t[:, :0] for t in out)
        if case == "one":
            return tuple(t[:, :1] for t in out)
        return tuple(t[:, :1].expand_as(t).contiguous() for t in out)  # coincident

    return peaks


def _patch_peaks(monkeypatch, case: str, head: str) -> None:
    fake = _degenerate_peaks(case)
    monkeypatch.setattr(instances, "topk_peaks", fake)  # L-/C-Instance proposals
    monkeypatch.setattr(centerpoint, "topk_peaks", fake)  # CenterPoint decoding
    # TransFusion needs at least one query (refused at construction, test below); its query init
    # takes one or coincident peaks.
    if not (case == "zero" and head == "transfusion"):
        monkeypatch.setattr(transfusion, "topk_peaks", fake)


@pytest.mark.parametrize("case", ["zero", "one", "coincident"])
@pytest.mark.parametrize("fusion", FUSIONS)
@pytest.mark.parametrize("head", ["transfusion", pytest.param("centerpoint", marks=pytest.mark.slow)])
def test_degenerate_proposals_stay_finite(monkeypatch, fusion, case, head):
    model = _model(fusion, head)
    _patch_peaks(monkeypatch, case, head)
    _, dets, _ = _run(model, _batch())
    expected = {"zero": 0, "one": 1}.get(case)
    if expected is not None and not (case == "zero" and head == "transfusion"):
        assert all(len(d.boxes) <= expected for d in dets)
    if case == "coincident":
        # Every detection comes from the one peak cell: untrained centre offsets stay within a few
        # cells (1.6 m each at the tiny size) of it.
        for d in dets:
            assert torch.allclose(d.boxes[:, :2], d.boxes[:1, :2].expand_as(d.boxes[:, :2]), atol=1.6 * 4)


def test_zero_transfusion_queries_are_refused_at_construction():
    # Composition refuses the value first (config/ranges.py)...
    with pytest.raises(ConfigError, match=r"head.num_proposals=0: must be >= 1"):
        compose_config([*TINY, "head.num_proposals=0"])
    # ...and the head itself, for a config built another way. Hydra's instantiate wraps the
    # ValueError and keeps its message.
    cfg = compose_config(TINY)
    cfg.head.num_proposals = 0
    with pytest.raises(
        InstantiationException, match=r"head.num_proposals must be >= 1 \(TransFusion: 200 queries\), got 0"
    ):
        build_detector(cfg)


@pytest.mark.parametrize("fusion", INSTANCE_FUSIONS)
def test_camera_proposals_all_outside_the_grid_stay_finite(monkeypatch, fusion):
    model = _model(fusion)
    original = instances.ProposalHead.proposals
    camera_head = model.fusion.camera_instance
    seen = []

    def proposals(self, preds):
        p = original(self, preds)
        if self is camera_head:
            p.boxes[..., 0] += 1000.0  # 1 km east: every RoI samples zeros
            seen.append(p.boxes[..., 0].min().item())
        return p

    monkeypatch.setattr(instances.ProposalHead, "proposals", proposals)
    _, _, aux = _run(model, _batch())
    assert seen and min(seen) > 900
    if fusion == "contrastalign":
        # No camera instance is a KNN candidate near any LiDAR instance that matches it well;
        # whatever retrieval picked, its camera RoI features were zeros.
        for entry in aux["viz"]["instances"]:
            assert entry["camera_boxes"][:, 0].min(initial=1e9) > 900


# ----------------------------------------------------------------------------- inputs
@pytest.mark.parametrize("fusion", FUSIONS)
def test_empty_point_cloud_stays_finite_and_the_lidar_bev_carries_nothing(fusion):
    def empty():
        batch = _batch()
        batch.points.zero_()
        batch.points_mask.zero_()
        return batch

    # A freshly initialised model (BatchNorm statistics at their start): exactly zero.
    torch.manual_seed(0)
    fresh = build_detector(compose_config([*TINY, f"fusion={fusion}"]))
    _, _, aux = _run(fresh, empty())
    if "lidar" in aux:
        assert not aux["lidar"].any(), "no points must give an all-zero LiDAR BEV"
    # With moved statistics (a trained model) an empty cloud maps to one fixed map: the same for
    # every sample, whatever its images, calibration or boxes.
    _, _, aux = _run(_model(fusion), empty())
    if "lidar" in aux:
        torch.testing.assert_close(aux["lidar"][0], aux["lidar"][1], rtol=0, atol=0)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_no_gt_boxes_give_finite_losses(fusion):
    batch = _batch()
    batch.gt_boxes = [b[:0] for b in batch.gt_boxes]
    batch.gt_labels = [b[:0] for b in batch.gt_labels]
    losses, _, _ = _run(_model(fusion), batch)
    # Nothing to regress: the box terms are exactly zero, the heatmap terms push everything down.
    for name, value in losses.items():
        if name.endswith("bbox"):
            assert float(value.detach()) == 0.0, name
    assert float(losses["loss_heatmap"].detach()) > 0


@pytest.mark.parametrize("fusion", FUSIONS)
def test_misalignment_that_empties_the_camera_bev_stays_finite(fusion):
    far = _batch("far_camera")
    assert float(far.cam2lidar[..., :3, 3].norm(dim=-1).min()) > 900
    model = _model(fusion)
    _, dets, aux = _run(model, far)
    if "camera" in aux:
        assert not aux["camera"].any(), "every frustum lies 1 km away: the camera BEV must be empty"
    if fusion == "lidar_only":
        # The corruption touches only what the cameras are told: a LiDAR-only model cannot see it.
        clean = build_dataset(compose_config(TINY), "val", train=False)
        with torch.no_grad():
            ref, _ = model.eval()(collate([clean[0], clean[1]]))
        for a, b in zip(dets, ref, strict=True):
            torch.testing.assert_close(a.boxes, b.boxes, rtol=0, atol=0)
