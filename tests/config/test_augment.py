"""``augment=none|misaligned``: the training-time misalignment recipe as one config choice.

The reference is the recipe as the issue and the tuning runs typed it by hand (five overrides):
composing ``augment=misaligned`` must give exactly the config those overrides give, for every
fusion (camera-BEV dropout only where the fusion's schema has it), and nothing else.
"""

from __future__ import annotations

import functools
from importlib.resources import files

import pytest
from omegaconf import OmegaConf

from contrastalign.config.compose import ConfigError, compose_config

# results/alignment_s100/e0e1.sh, "SAME=": the recipe before it had a name.
BY_HAND_DATA = [
    "data.augment.misalign_prob=0.5",
    "data.augment.misalign_mode=graphbev_code",
    "data.augment.lag_prob=0.25",
    "data.augment.lag_max_s=0.5",
]
BY_HAND_FUSION = ["fusion.camera_dropout=0.2"]
FUSIONS = sorted(
    p.name.removesuffix(".yaml")
    for p in files("contrastalign.conf").joinpath("fusion").iterdir()
    if p.name.endswith(".yaml")
)


def _plain(cfg) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)


@functools.cache
def _has_camera_dropout(fusion: str) -> bool:
    """The fusion's schema (generated from its constructor, base classes' parameters included)
    has the key; the instance fusions take it through ``**kwargs``."""
    return "camera_dropout" in compose_config([f"fusion={fusion}"]).fusion


@pytest.mark.parametrize("fusion", FUSIONS)
def test_the_recipe_is_the_five_overrides_typed_by_hand(fusion):
    by_hand = BY_HAND_DATA + (BY_HAND_FUSION if _has_camera_dropout(fusion) else [])
    named = compose_config(["augment=misaligned", f"fusion={fusion}"])
    assert _plain(named) == _plain(compose_config([f"fusion={fusion}", *by_hand]))


@pytest.mark.parametrize("fusion", ["concat", "contrastalign_local", "lidar_only"])
def test_the_recipe_gives_its_values_over_the_bench_preset(fusion):
    cfg = compose_config(["preset=bench", f"fusion={fusion}", "augment=misaligned"])
    a = cfg.data.augment
    assert (a.misalign_prob, a.misalign_mode, a.lag_prob, a.lag_max_s) == (0.5, "graphbev_code", 0.25, 0.5)
    if fusion == "lidar_only":
        assert "camera_dropout" not in cfg.fusion  # no camera BEV to drop
    else:
        assert cfg.fusion.camera_dropout == 0.2
    # The rest of the preset stays: the recipe changes the training data, not the sizes.
    assert cfg.trainer.max_steps == compose_config(["preset=bench", f"fusion={fusion}"]).trainer.max_steps


def test_the_command_line_wins_over_the_recipe():
    cfg = compose_config(
        ["augment=misaligned", "fusion=concat", "fusion.camera_dropout=0.1", "data.augment.lag_prob=0.0"]
    )
    assert cfg.fusion.camera_dropout == 0.1 and cfg.data.augment.lag_prob == 0.0
    assert cfg.data.augment.misalign_prob == 0.5  # the recipe's other values stay


def test_the_default_is_clean_training_and_adds_no_key():
    default = compose_config([])
    assert _plain(default) == _plain(compose_config(["augment=none"]))
    a = default.data.augment
    assert (a.misalign_prob, a.lag_prob, default.fusion.camera_dropout) == (0.0, 0.0, 0.0)
    # The recipe is values, not a node: stored run configs keep their shape (older ones load as
    # they are); Hydra's .hydra/hydra.yaml records the choice (hydra.runtime.choices.augment).
    assert "augment" not in default
    assert "augment" not in compose_config(["augment=misaligned"])


def test_every_fusion_with_camera_dropout_has_its_recipe_file():
    """A new fusion with a camera BEV gets the recipe's dropout only through its own file."""
    have = {
        p.name.removeprefix("misaligned_").removesuffix(".yaml")
        for p in files("contrastalign.conf").joinpath("augment", "fusion").iterdir()
        if p.name.endswith(".yaml")
    }
    assert have == {f for f in FUSIONS if _has_camera_dropout(f)}


@pytest.mark.parametrize(
    "override,needle",
    [("augment=misalign", "augment/misalign"), ("fusion.camera_dropout=abc", "camera_dropout")],
)
def test_a_wrong_choice_or_value_fails_naming_it(override, needle):
    with pytest.raises(ConfigError) as e:
        compose_config(["augment=misaligned", override])
    assert needle in str(e.value)
