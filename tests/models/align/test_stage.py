"""The alignment stage in the detector (models/align/stage.py, models/detector.py): it runs
first, everything downstream projects with its estimate, and at inference it never reads the
recorded truth (``Batch.true_cam2lidar``, ``Batch.true_cam_lag``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from contrastalign.config.compose import compose_config
from contrastalign.data.collate import collate
from contrastalign.data.dataset import build_source
from contrastalign.data.misalign import Corrupt, parse_noise
from contrastalign.models.align import EdgeAlign, NoAlign
from contrastalign.models.detector import build_detector


@pytest.fixture(scope="module")
def setup():
    cfg = compose_config(["preset=demo", "align=edges", "data.num_val=2", "data.cache_dir=null"])
    source = build_source(cfg.data, "val")
    torch.manual_seed(0)
    model = build_detector(cfg).eval()
    samples = [Corrupt(parse_noise("spatial:graphbev_code"))(source, i) for i in range(2)]
    return cfg, model, collate(samples), source


def test_the_stage_is_built_from_the_config(setup):
    cfg, model, _, _ = setup
    assert isinstance(model.align, EdgeAlign)
    plain = compose_config(["preset=demo"])
    assert isinstance(build_detector(plain).align, NoAlign)


def test_outputs_do_not_change_when_the_truth_is_nan(setup):
    _, model, batch, _ = setup
    blind = dataclasses.replace(
        batch,
        true_cam2lidar=torch.full_like(batch.true_cam2lidar, float("nan")),
        true_cam_lag=torch.full_like(batch.true_cam_lag, float("nan")),
    )
    with torch.no_grad():
        dets_a, aux_a = model(batch)
        dets_b, aux_b = model(blind)
    torch.testing.assert_close(aux_a["align"].cam2lidar, aux_b["align"].cam2lidar, rtol=0, atol=0)
    for a, b in zip(dets_a, dets_b):
        torch.testing.assert_close(a.boxes, b.boxes, rtol=0, atol=0)
        torch.testing.assert_close(a.scores, b.scores, rtol=0, atol=0)
    torch.testing.assert_close(aux_a["fused"], aux_b["fused"], rtol=0, atol=0)


def test_downstream_parts_project_with_the_estimate(setup):
    """The camera BEV of the aligned forward is the one computed from the batch told the
    estimate, and differs from the one computed from the told (corrupted) calibration."""
    _, model, batch, _ = setup
    with torch.no_grad():
        _, aux = model(batch)
        estimate = aux["align"].cam2lidar
        told_bev, _ = model.camera_bev(batch)
        est_bev, _ = model.camera_bev(dataclasses.replace(batch, cam2lidar=estimate))
    assert not torch.allclose(estimate, batch.cam2lidar)
    torch.testing.assert_close(aux["camera"], est_bev)
    assert not torch.allclose(aux["camera"], told_bev)


def test_the_estimate_is_closer_to_the_truth(setup):
    _, model, batch, _ = setup
    with torch.no_grad():
        _, aux = model(batch)
    err_told = (batch.cam2lidar - batch.true_cam2lidar).abs().amax()
    err_est = (aux["align"].cam2lidar - batch.true_cam2lidar).abs().amax()
    assert err_est < 0.1 * err_told


def test_the_stage_is_off_in_training_unless_asked(setup):
    _, model, batch, _ = setup
    stage = model.align
    stage.train()
    try:
        out, aligned = stage(batch)
        assert aligned is None and out is batch
        stage.run_in_training = True
        out, aligned = stage(batch)
        assert aligned is not None and not torch.equal(out.cam2lidar, batch.cam2lidar)
    finally:
        stage.run_in_training = False
        stage.eval()


def test_no_align_is_the_identity(setup):
    _, _, batch, _ = setup
    out, aligned = NoAlign()(batch)
    assert out is batch and aligned is None


def test_a_stored_config_without_align_evaluates_without_one():
    """Checkpoints written before the stage existed store no ``align``; they evaluate with none
    and may be given one (engine/run.py:checkpoint_config)."""
    from omegaconf import OmegaConf

    from contrastalign.engine.run import checkpoint_config

    cfg = compose_config(["preset=demo"])
    stored = OmegaConf.to_container(cfg, resolve=True)
    stored.pop("align")
    state = {"config": OmegaConf.to_yaml(OmegaConf.create(stored))}
    assert checkpoint_config(state, "ckpt", []).align._target_.endswith("NoAlign")
    got = checkpoint_config(state, "ckpt", ["align=edges", "align.margin=0.3"])
    assert got.align._target_.endswith("EdgeAlign") and got.align.margin == 0.3
    assert np.isclose(got.align.max_lag_s, 0.5)
