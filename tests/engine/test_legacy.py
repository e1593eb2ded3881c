"""Stored configs of older versions get today's targets and key names, and nothing else."""

from __future__ import annotations

import copy

from hydra.utils import get_class

from contrastalign.engine.legacy import MOVED_MODULES, upgrade_config


def test_every_moved_target_resolves_and_nothing_else_changes():
    old = {
        "backbone": {"_target_": "contrastalign.models.image_encoder.ImageEncoder", "arch": "tiny"},
        "view_transform": {
            "_target_": "contrastalign.models.view_transforms.graph_depth.GraphDepthLSSTransform",
            "k": 4,
            "out_channels": 32,
        },
        "lidar": {"_target_": "contrastalign.models.lidar_encoders.PillarEncoder", "pfn_channels": 32},
        "fusion": {"_target_": "contrastalign.models.fusion.concat.ConcatFusion", "out_channels": 64},
        "k": 8,
        "tau": 0.1,
    }
    cfg = copy.deepcopy(old)
    notes = upgrade_config(cfg)
    assert len(notes) == 4  # three moved targets, one renamed key
    for section in ("backbone", "view_transform", "lidar", "fusion"):
        get_class(cfg[section]["_target_"])  # importable today
    assert cfg["view_transform"] == {
        "_target_": "contrastalign.models.camera.graph_depth.GraphDepthLSSTransform",
        "num_neighbours": 4,
        "out_channels": 32,
    }
    assert cfg["fusion"] == old["fusion"] and cfg["k"] == 8 and cfg["tau"] == 0.1
    assert cfg["backbone"]["arch"] == "tiny" and cfg["lidar"]["pfn_channels"] == 32
    assert upgrade_config(cfg) == []  # today's config is left alone


def test_the_moved_modules_are_gone_and_their_successors_exist():
    import importlib
    import importlib.util

    for old, new in MOVED_MODULES.items():
        assert importlib.util.find_spec(new) is not None, new
        try:
            missing = importlib.util.find_spec(old) is None
        except ModuleNotFoundError:
            missing = True
        assert missing, f"{old} still exists: remove it from MOVED_MODULES or from the tree"


def test_a_depth_lss_k_is_not_renamed():
    cfg = {"view_transform": {"_target_": "contrastalign.models.camera.depth_lss.DepthLSSTransform", "k": 3}}
    assert upgrade_config(cfg) == [] and cfg["view_transform"]["k"] == 3
