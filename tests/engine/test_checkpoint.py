"""Checkpoints: atomic writes, 0644 files, truncated and unsafe files refused with clear errors,
RNG states round-trip, and a checkpoint of another model variant refused with the key diff."""

from __future__ import annotations

import os
import random
import stat

import numpy as np
import pytest
import torch
from ca_run_helpers import TINY

from contrastalign.config.compose import compose_config
from contrastalign.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from contrastalign.models.detector import build_detector
from contrastalign.models.init import init_camera_from, init_fuser_from_lidar, init_model_from


def _state(value: float) -> dict:
    return {
        "format_version": 1,
        "model": {"w": torch.full((3, 4), value), "b": torch.arange(4.0)},
        "step": int(value),
        "rng": rng_state(),
        "hooks": {"EvalHook": {"best": 0.5, "history": [[2, {"mAP": 0.5}]]}},
        "config": "seed: 0\n",
    }


def test_round_trip_and_permissions(tmp_path):
    path = save_checkpoint(_state(1.0), tmp_path / "ck" / "last.pt")
    got = load_checkpoint(path)
    assert got["step"] == 1
    torch.testing.assert_close(got["model"]["w"], torch.full((3, 4), 1.0))
    assert got["hooks"]["EvalHook"]["history"] == [[2, {"mAP": 0.5}]]
    # mkstemp creates 0600; a checkpoint is a shared run output like metrics.json.
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o644


@pytest.mark.parametrize("keep", [0, 1, 64, 0.5, -1])
def test_truncated_checkpoint_is_refused(tmp_path, keep):
    path = save_checkpoint(_state(2.0), tmp_path / "last.pt")
    data = path.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else (len(data) + keep if keep < 0 else keep)
    path.write_bytes(data[:n])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "truncated or corrupt" in msg and "previous checkpoint" in msg


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "absent.pt")
    foreign = tmp_path / "weights.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    with pytest.raises(CheckpointError, match="no 'model' entry"):
        load_checkpoint(foreign)


class _Payload:
    """Unpickling this would create a marker file: proof that the loader executed it."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickled_object_is_refused_not_executed(tmp_path):
    marker = tmp_path / "executed"
    path = tmp_path / "evil.pt"
    torch.save({"model": {}, "evil": _Payload(marker)}, path)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert str(path) in msg and "weights_only=True" in msg and "will not be unpickled" in msg
    assert not marker.exists()


@pytest.mark.parametrize("exc", [OSError("disk gone"), KeyboardInterrupt()])
def test_crash_before_rename_keeps_previous_checkpoint(tmp_path, exc):
    path = save_checkpoint(_state(1.0), tmp_path / "last.pt")
    before = path.read_bytes()
    seen = []

    def crash(tmp):
        seen.append(tmp)
        assert tmp.exists() and tmp.parent == path.parent  # the new state is fully written here
        raise exc

    with pytest.raises(type(exc)):
        save_checkpoint(_state(9.0), path, _before_rename=crash)
    assert seen and not seen[0].exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"], "a temp file was left behind"
    assert path.read_bytes() == before
    assert load_checkpoint(path)["step"] == 1


def test_rng_states_round_trip_through_a_checkpoint(tmp_path):
    torch.manual_seed(3)
    np.random.seed(4)
    random.seed(5)
    np.random.standard_normal()  # leave a cached Gaussian in NumPy's state
    path = save_checkpoint({"model": {}, "rng": rng_state()}, tmp_path / "r.pt")
    expected = (torch.rand(5), np.random.standard_normal(5), [random.random() for _ in range(5)])
    torch.rand(7), np.random.rand(7), random.random()  # move every stream on
    set_rng_state(load_checkpoint(path)["rng"])
    got = (torch.rand(5), np.random.standard_normal(5), [random.random() for _ in range(5)])
    torch.testing.assert_close(got[0], expected[0], rtol=0, atol=0)
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2] == expected[2]


@pytest.fixture(scope="module")
def concat_model():
    torch.manual_seed(0)
    return build_detector(compose_config([*TINY, "fusion=concat"]))


def test_other_variant_is_refused_with_key_diff(concat_model):
    lidar_only = build_detector(compose_config([*TINY, "fusion=lidar_only"]))
    sd = concat_model.state_dict()
    unexpected = sorted(set(sd) - set(lidar_only.state_dict()))
    assert unexpected, "concat has a camera branch that lidar_only lacks"
    with pytest.raises(CheckpointError) as e:
        load_model_state(lidar_only, sd, "concat.pt")
    msg = str(e.value)
    assert "concat.pt" in msg and "does not fit this model" in msg
    assert f"({len(unexpected)} in all)" in msg
    line = next(x for x in msg.splitlines() if "unexpected keys" in x)
    # Every module of the missing camera branch is named, with its number of keys.
    for top in sorted({k.split(".")[0] for k in unexpected}):
        n = sum(k.split(".")[0] == top for k in unexpected)
        assert f"{top}.* ({n})" in line, line
    assert unexpected[0] in line


def test_changed_width_is_refused_with_shapes(concat_model):
    narrow = build_detector(compose_config([*TINY, "fusion=concat", "fusion.out_channels=48"]))
    with pytest.raises(CheckpointError) as e:
        load_model_state(narrow, concat_model.state_dict(), "wide.pt")
    msg = str(e.value)
    assert "shape mismatches" in msg and "missing keys" not in msg and "unexpected keys" not in msg
    wide, thin = concat_model.state_dict(), narrow.state_dict()
    differing = sorted(k for k in wide if wide[k].shape != thin[k].shape)
    assert differing
    for k in differing[:3]:
        assert f"{k}: checkpoint {tuple(wide[k].shape)} vs model {tuple(thin[k].shape)}" in msg, msg


def test_matching_state_loads(concat_model):
    torch.manual_seed(1)
    other = build_detector(compose_config([*TINY, "fusion=concat"]))
    load_model_state(other, concat_model.state_dict(), "same.pt")
    for k, v in concat_model.state_dict().items():
        assert torch.equal(other.state_dict()[k], v)


def test_init_from_lidar_only_copies_the_shared_tensors_and_keeps_the_rest_fresh():
    """trainer.init_from (BEVFusion's load_from): a concat model starts from a LiDAR-only one."""
    torch.manual_seed(3)
    lidar = build_detector(compose_config([*TINY, "fusion=lidar_only"]))
    torch.manual_seed(4)
    fused = build_detector(compose_config([*TINY, "fusion=concat"]))
    fresh = {k: v.clone() for k, v in fused.state_dict().items()}
    src = lidar.state_dict()
    report = init_model_from(fused, src, "lidar.pt")
    got = fused.state_dict()
    # Brute force over every tensor: copied exactly where name and shape agree, else untouched.
    for k, v in got.items():
        if k in src and src[k].shape == v.shape:
            assert torch.equal(v, src[k]), k
            assert k in report["loaded"]
        else:
            assert torch.equal(v, fresh[k]), k
    assert report["loaded"] and not report["unused"]
    assert {k.split(".")[0] for k in report["new"]} == {"image_encoder", "view_transform"}
    # The fuser's first conv gains the camera channels: reported with both shapes, kept fresh.
    assert len(report["shape_mismatch"]) == 1 and report["shape_mismatch"][0].startswith(
        "fusion.fuser.0.weight:"
    )
    # Some weights did change (the two models were drawn from different seeds).
    assert any(not torch.equal(got[k], fresh[k]) for k in report["loaded"])


def test_init_from_an_unrelated_state_dict_is_refused(concat_model):
    with pytest.raises(CheckpointError, match=r"trainer.init_from=other.pt: no tensor .* unrelated model"):
        init_model_from(
            concat_model, {"w": torch.zeros(3), "fusion.fuser.0.weight": torch.zeros(1)}, "other.pt"
        )


def test_init_camera_from_copies_the_camera_branch_and_nothing_else():
    """trainer.init_camera_from: a concat model, already started from a LiDAR-only one, takes
    its image encoder and view transform from a camera-only model; every other tensor stays."""
    torch.manual_seed(5)
    camera = build_detector(compose_config([*TINY, "fusion=camera_only"]))
    torch.manual_seed(6)
    fused = build_detector(compose_config([*TINY, "fusion=concat"]))
    before = {k: v.clone() for k, v in fused.state_dict().items()}
    src = camera.state_dict()
    loaded = init_camera_from(fused, src, "camera.pt")
    got = fused.state_dict()
    camera_keys = sorted(k for k in got if k.split(".", 1)[0] in ("image_encoder", "view_transform"))
    assert loaded == camera_keys and camera_keys
    for k, v in got.items():
        if k in camera_keys:
            assert torch.equal(v, src[k]), k
        else:  # the camera-only model's fuser and head are not taken, although their names match
            assert torch.equal(v, before[k]), k
    assert any(not torch.equal(src[k], before[k]) for k in camera_keys)
    assert any(k.startswith("head.") and not torch.equal(src[k], got[k]) for k in got if k in src)


def test_init_camera_from_refuses_a_checkpoint_or_model_without_a_camera(concat_model):
    lidar = build_detector(compose_config([*TINY, "fusion=lidar_only"]))
    with pytest.raises(CheckpointError, match=r"init_camera_from=l.pt: the checkpoint has no camera branch"):
        init_camera_from(concat_model, lidar.state_dict(), "l.pt")
    with pytest.raises(CheckpointError, match=r"init_camera_from=c.pt: this model has no camera branch"):
        init_camera_from(lidar, concat_model.state_dict(), "c.pt")


def test_init_camera_from_refuses_a_camera_branch_of_another_shape(concat_model):
    """A view transform with other depth bins would load only in part: refused, naming the
    tensors, and the model is left as it was."""
    other = build_detector(compose_config([*TINY, "fusion=camera_only", "view_transform.out_channels=16"]))
    before = {k: v.clone() for k, v in concat_model.state_dict().items()}
    with pytest.raises(
        CheckpointError,
        match=r"(?s)camera branch does not fit this model.*\n  shape mismatches: view_transform\.",
    ):
        init_camera_from(concat_model, other.state_dict(), "o.pt")
    for k, v in concat_model.state_dict().items():
        assert torch.equal(v, before[k]), k


@pytest.mark.parametrize("fusion", ["concat", "contrastalign", "graphbev"])
def test_init_fuser_lidar_starts_the_fused_model_as_the_lidar_only_one(fusion):
    """trainer.init_fuser=lidar: after init_from and the fuser copy, the fused model's BEV,
    heatmap and boxes equal the LiDAR-only model's on real synthetic samples (the reference is
    the LiDAR-only model itself), while BEVFusion's fresh fuser gives another BEV; and a
    training step then moves the camera weights of the fuser off zero."""
    from contrastalign.data.collate import collate
    from contrastalign.data.dataset import build_dataset

    over = list(TINY)
    torch.manual_seed(1)
    lidar = build_detector(compose_config([*over, "fusion=lidar_only"])).eval()
    with torch.no_grad():  # non-trivial BN statistics, so a mismatch could not hide behind them
        for m in lidar.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    cfg = compose_config([*over, f"fusion={fusion}"])
    torch.manual_seed(2)
    fused = build_detector(cfg)
    init_model_from(fused, lidar.state_dict(), "l.pt")
    batch = collate([build_dataset(cfg, "train")[i] for i in range(2)])
    fused.eval()
    with torch.no_grad():
        fresh_bev = fused(batch)[1]["fused"]
    span = init_fuser_from_lidar(fused, lidar.state_dict(), "l.pt")
    c_lidar = lidar.fusion.fuser[0].weight.shape[1]
    assert span[1] - span[0] == c_lidar
    with torch.no_grad():
        want_det, want = lidar(batch)
        got_det, got = fused(batch)
    assert not torch.allclose(fresh_bev, want["fused"], atol=1e-3)
    torch.testing.assert_close(got["fused"], want["fused"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got["heatmap"], want["heatmap"], atol=1e-5, rtol=1e-5)
    assert len(got_det) == len(want_det) == 2  # one Detections per sample: zip cannot drop any
    for g, w in zip(got_det, want_det):
        torch.testing.assert_close(g.boxes, w.boxes, atol=1e-4, rtol=1e-4)
    weight = fused.fusion.fuser[0].weight
    outside = torch.ones(weight.shape[1], dtype=torch.bool)
    outside[span[0] : span[1]] = False
    assert torch.count_nonzero(weight[:, outside]) == 0
    fused.train()
    losses = fused(batch)
    sum(losses.values()).backward()
    assert weight.grad[:, : span[0]].abs().sum() > 0  # the camera channels learn from step 1


def test_init_fuser_lidar_refuses_a_checkpoint_that_is_not_lidar_only(concat_model):
    """A concat checkpoint's fuser takes camera channels too: refused with both shapes, and
    the model is left as it was; so is a model without a LiDAR input."""
    other = build_detector(compose_config([*TINY, "fusion=concat"]))
    before = {k: v.clone() for k, v in concat_model.state_dict().items()}
    with pytest.raises(
        CheckpointError, match=r"init_fuser=lidar: c.pt's fusion.fuser.0.weight has shape .*fusion=lidar_only"
    ):
        init_fuser_from_lidar(concat_model, other.state_dict(), "c.pt")
    with pytest.raises(CheckpointError, match=r"init_fuser=lidar: x.pt has no fusion.fuser.0.weight"):
        init_fuser_from_lidar(concat_model, {"w": torch.zeros(1)}, "x.pt")
    assert all(torch.equal(v, before[k]) for k, v in concat_model.state_dict().items())
    camera = build_detector(compose_config([*TINY, "fusion=camera_only"]))
    with pytest.raises(CheckpointError, match=r"this model's fusion has no LiDAR input"):
        init_fuser_from_lidar(camera, other.state_dict(), "c.pt")
