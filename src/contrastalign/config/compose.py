"""Compose the config outside a Hydra app (tests, the viz CLI, benchmarks)."""

from __future__ import annotations

from collections.abc import Sequence

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.initialize import get_gh_backup, restore_gh_from_backup
from omegaconf import DictConfig

from contrastalign.config.schema import register_configs

__all__ = ["compose_config", "ConfigError"]


class ConfigError(ValueError):
    """A configuration could not be composed; the message names the key or option."""


def compose_config(overrides: Sequence[str] = (), config_name: str = "config") -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides, validated by the schema.

    Raises ``ConfigError`` with Hydra's explanation (which names the offending key) on an
    unknown key, a wrong type or an unknown group option.
    """
    register_configs()
    # Inside a running Hydra app (a training job composing an align option for eval.align_also),
    # the app's own Hydra state is put back afterwards: its sweep's next jobs still need it.
    backup = get_gh_backup()
    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="contrastalign.conf", version_base="1.3"):
            cfg = compose(config_name=config_name, overrides=list(overrides))
    except Exception as e:  # hydra raises several types; all mean "this config is wrong"
        msg = str(e)
        cause = e.__cause__
        if cause is not None and str(cause) not in msg:
            msg = f"{msg}\n{cause}"
        raise ConfigError(f"invalid configuration (overrides: {list(overrides)}):\n{msg}") from e
    finally:
        if backup is not None and backup.is_initialized():
            restore_gh_from_backup(backup)
    from contrastalign.config.ranges import check_ranges

    check_ranges(cfg)  # values outside their fields' ranges (k=-1, tau=2), named key by key
    return cfg
