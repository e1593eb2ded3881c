"""Choice fields are Enums: a wrong value fails at composition, naming the key and the allowed
values; each Enum holds exactly the names its consumer accepts; the values still compare,
hash and format as the strings they stand for."""

from __future__ import annotations

import pytest

from contrastalign.config import choices as C
from contrastalign.config.compose import ConfigError, compose_config


def test_each_enum_is_what_its_code_accepts():
    from contrastalign.data.misalign import KINDS, SPATIAL_PRESETS, TRAIN_MISALIGN_MODES
    from contrastalign.engine.run import autocast_dtype
    from contrastalign.models.camera.backbones import BACKBONES
    from contrastalign.models.camera.graph_depth import KNN_BACKENDS
    from contrastalign.models.camera.lss import BEV_POOL_CHOICES
    from contrastalign.models.fusion.contrastalign import INSTANCE_CONV, ORACLE
    from contrastalign.models.heads.targets import RADIUS_RULES
    from contrastalign.models.init import INIT_FUSER

    expected = {
        C.InitFuser: INIT_FUSER,
        C.Arch: tuple(BACKBONES),
        C.BevPool: BEV_POOL_CHOICES,
        C.KnnBackend: KNN_BACKENDS,
        C.InstanceConv: INSTANCE_CONV,
        C.RadiusRule: RADIUS_RULES,
        C.NoiseKind: KINDS,
        C.SpatialPreset: SPATIAL_PRESETS,
        C.Oracle: ORACLE,
        C.MisalignMode: TRAIN_MISALIGN_MODES,
    }
    for enum, names in expected.items():
        assert sorted(m.value for m in enum) == sorted(names), enum.__name__
    import torch

    from contrastalign.engine.levers import resolve_autocast

    for m in C.Autocast:  # every member resolves to a dtype the trainer knows
        autocast_dtype(resolve_autocast(m, torch.device("cpu")))
    for enum in (C.LossForm, C.RotationMode, C.Modality, *expected):
        assert all(m.name == m.value for m in enum), f"{enum.__name__}: names must equal values"


@pytest.mark.parametrize(
    "override, allowed",
    [
        ("trainer.autocast=fp8", "[none, bf16, fp16, auto]"),
        ("trainer.init_fuser=camera", "[fresh, lidar]"),
        ("view_transform.bev_pool=cuda", "[fast, fused, naive, sort_interval]"),
        ("backbone.arch=vit", "[tiny, resnet18, resnet50, swin_t]"),
        ("head.radius_rule=round", "[centerpoint, exact]"),
        ("noise.kind=gaussian", "[clean, spatial, temporal]"),
        ("noise.preset=dong", "[dong2023, graphbev_code, continuous]"),
        ("noise.rotation_mode=euler", "[entries, rigid]"),
        ("noise.modality=radar", "[camera, lidar]"),
    ],
)
def test_a_wrong_choice_fails_at_composition_listing_the_allowed_values(override, allowed):
    with pytest.raises(ConfigError) as e:
        compose_config([override])
    msg = str(e.value)
    assert f"expected one of {allowed}" in msg and f"full_key: {override.split('=')[0]}" in msg


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["fusion=contrastalign", "fusion.loss_form=eq9"], "fusion.loss_form"),
        (["fusion=contrastalign", "fusion.instance_conv=sparse2"], "fusion.instance_conv"),
        (["fusion=graphbev", "view_transform.knn_backend=faiss"], "view_transform.knn_backend"),
        (["fusion=contrastalign", "fusion.oracle=cheat"], "fusion.oracle"),
        (["fusion=contrastalign_local", "fusion.oracle=cheat"], "fusion.oracle"),
        (["data.augment.misalign_mode=gauss"], "data.augment.misalign_mode"),
    ],
)
def test_fusion_choices_fail_too(overrides, key):
    with pytest.raises(ConfigError, match=f"full_key: {key}"):
        compose_config(overrides)


def test_choice_values_behave_as_strings():
    cfg = compose_config(["trainer.autocast=fp16", "noise=spatial", "noise.rotation_mode=rigid"])
    a = cfg.trainer.autocast
    assert isinstance(a, C.Autocast) and a == "fp16" and f"{a}" == "fp16" and str(a) == "fp16"
    assert {"fp16": 1}[a] == 1 and a in ("bf16", "fp16") and repr(a) == "'fp16'"
    from omegaconf import OmegaConf

    assert "autocast: fp16" in OmegaConf.to_yaml(cfg)  # a stored config holds the plain string
    from contrastalign.data.misalign import noise_from_config

    assert noise_from_config(cfg.noise).name == f"dong2023_s{cfg.noise.severity}_rigid"
