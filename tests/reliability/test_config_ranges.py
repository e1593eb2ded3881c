"""Values outside their fields' ranges fail at composition, naming the key, the value and the
range (``config/ranges.py``): ``k=-1`` and ``tau=2`` trained to the end before."""

from __future__ import annotations

import pytest
from ca_run_helpers import TINY, describe, run_cli

from contrastalign.config.compose import ConfigError, compose_config


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["k=-1"], "k=-1: must be >= 1, as the number of nearest camera instances"),
        (["tau=2"], "tau=2.0: must be in [0, 1), as the BEV IoU threshold"),
        (["tau=-0.1"], "tau=-0.1: must be in [0, 1)"),
        (["temperature=0"], "temperature=0.0: must be > 0, as the InfoNCE temperature"),
        (["fusion=contrastalign", "fusion.k=0"], "fusion.k=0: must be >= 1"),
        (["fusion=graphbev", "k=0"], "k=0: must be >= 1"),
        (["trainer.lr=-0.001"], "trainer.lr=-0.001: must be > 0, as the learning rate"),
        (["trainer.pct_start=1"], "trainer.pct_start=1.0: must be in (0, 1)"),
        (["trainer.max_steps=0"], "trainer.max_steps=0: must be >= 1"),
        (["eval.batch_size=0"], "eval.batch_size=0: must be >= 1"),
        (["noise=spatial", "noise.severity=6"], "noise.severity=6: must be in [1, 5]"),
        (
            ["data.world.lidar_dropout=1.5"],
            "data.world.lidar_dropout=1.5: must be in [0, 1], as a probability",
        ),
        (
            ["data.world.classes.car.moving_fraction=2"],
            "data.world.classes.car.moving_fraction=2.0: must be in [0, 1]",
        ),
        (["head.max_boxes=600"], "head.max_boxes=600: must be in [1, 500]"),
        (["backbone.widths=[16,0,64,128]"], "backbone.widths=[16, 0, 64, 128]: every element must be >= 1"),
        (["grid.dbound=[1.0,60.0,0.0]"], "grid.dbound=[1.0, 60.0, 0.0]: must be [min, max, step]"),
        (["data=nuscenes", "data.root=/x", "data.num_sweeps=-1"], "data.num_sweeps=-1: must be >= 0"),
    ],
)
def test_out_of_range_values_name_key_and_range(overrides, expected):
    with pytest.raises(ConfigError) as e:
        compose_config(overrides)
    assert expected in str(e.value), str(e.value)


def test_every_bad_value_is_listed_at_once():
    with pytest.raises(ConfigError) as e:
        compose_config(["k=-1", "tau=2"])
    assert "k=-1" in str(e.value) and "tau=2.0" in str(e.value)


@pytest.mark.parametrize(
    "override, expected", [("k=-1", "k=-1: must be >= 1"), ("tau=2", "tau=2.0: must be in [0, 1)")]
)
def test_train_refuses_before_building_anything(tmp_path, override, expected):
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*TINY, "fusion=contrastalign", override, f"hydra.run.dir={run_dir}"],
        timeout=120,
    )
    assert r.returncode == 1, describe(r)
    assert (
        f"contrastalign-train: error: invalid configuration: values out of range:\n  {expected}" in r.stderr
    ), describe(r)
    assert "Traceback" not in r.stderr and "train step" not in r.stderr
    assert not (run_dir / "checkpoints").exists()
