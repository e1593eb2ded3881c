"""One source per default: the model groups' schemas come from the constructors, and no group
YAML or preset restates a default that its schema already holds."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re
from importlib.resources import files

import pytest
from omegaconf import OmegaConf

import contrastalign.config as pkg


def _stored_schemas() -> dict[tuple[str, str], type]:
    """Every ``(group, name)`` the config modules store, with its schema."""
    out: dict[tuple[str, str], type] = {}

    class Recorder:
        def store(self, name, node, group=None):
            out[(group, name)] = node

    for info in pkgutil.iter_modules(pkg.__path__):
        register = getattr(importlib.import_module(f"{pkg.__name__}.{info.name}"), "register", None)
        if callable(register):
            register(Recorder())
    return out


SCHEMAS = _stored_schemas()
MODEL_GROUPS = ("backbone", "view_transform", "lidar", "fusion", "head")
CONF = files("contrastalign.conf")


def _option_yamls():
    for group in sorted({g for g, _ in SCHEMAS if g}):
        for p in sorted(CONF.joinpath(group).iterdir(), key=lambda p: p.name):
            if p.name.endswith(".yaml"):
                yield group, p


@pytest.mark.parametrize("group", MODEL_GROUPS)
def test_model_schemas_are_the_constructors(group):
    """Reference: ``inspect.signature`` of the class each schema builds. Every field but
    ``_target_`` is a constructor parameter with the same default, and every keyword parameter
    the detector does not pass itself is a field."""
    passed_by_detector = {"in_channels", "camera_channels", "lidar_channels", "depth_in_channels"}
    schemas = {s for (g, _), s in SCHEMAS.items() if g == group}
    assert schemas
    for schema in schemas:
        params: dict = {}
        for cls in schema.TARGET.__mro__:  # a **kwargs constructor forwards to its base's
            if "__init__" not in vars(cls) or not cls.__module__.startswith("contrastalign."):
                continue
            sig = inspect.signature(cls.__init__).parameters
            for n, p in sig.items():
                if n != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                    params.setdefault(n, p.default)
            if not any(p.kind == p.VAR_KEYWORD for p in sig.values()):
                break
        fields = {f.name: f for f in dataclasses.fields(schema) if f.name != "_target_"}
        assert set(params) - passed_by_detector <= set(fields), schema.__name__
        for name, default in params.items():
            if name in passed_by_detector or default is inspect.Parameter.empty:
                continue
            f = fields[name]
            value = f.default_factory() if f.default is dataclasses.MISSING else f.default
            assert value == (list(default) if isinstance(default, tuple) else default), (
                schema.__name__,
                name,
            )


def _body(text: str) -> dict:
    """The YAML's keys, interpolations unresolved, without the defaults list."""
    node = OmegaConf.to_container(OmegaConf.create(text), resolve=False)
    node.pop("defaults", None)
    return node


@pytest.mark.parametrize("group,path", list(_option_yamls()), ids=lambda v: getattr(v, "name", v))
def test_no_option_yaml_restates_a_schema_default(group, path):
    text = path.read_text()
    m = re.search(r"^  - (\w+_schema)$", text, re.M)
    assert m, f"{group}/{path.name} is not typed by a schema (defaults: [<name>_schema, _self_])"
    defaults = OmegaConf.to_container(OmegaConf.structured(SCHEMAS[(group, m.group(1))]), resolve=False)
    restated = [
        key
        for key, value in _body(text).items()
        if not (isinstance(value, str) and "${" in value)
        and not (isinstance(value, list) and any(isinstance(v, str) and "${" in v for v in value))
        and key in defaults
        and value == defaults[key]
    ]
    assert not restated, f"{group}/{path.name} restates its schema's defaults: {restated}"


def test_the_nuscenes_preset_states_only_what_differs_from_the_paper_sizes():
    """The constructors (and the grid and image schemas) default to the paper's sizes
    (BEVFusion nuScenes), so the preset that asks for them sets only what is not a default."""
    from contrastalign.config.schema import GridConfig, ImageConfig

    by_target = {s.TARGET: s for s in SCHEMAS.values() if hasattr(s, "TARGET")}
    from hydra.utils import get_class

    from contrastalign.config.compose import compose_config

    cfg = compose_config(["preset=nuscenes"])
    body = _body(CONF.joinpath("preset", "nuscenes.yaml").read_text())
    schema_of = {"grid": GridConfig, "image": ImageConfig}
    schema_of |= {g: by_target[get_class(cfg[g]._target_)] for g in MODEL_GROUPS}
    checked = 0
    for section, values in body.items():
        if section not in schema_of:
            continue
        defaults = OmegaConf.to_container(OmegaConf.structured(schema_of[section]), resolve=False)
        for key, value in values.items():
            assert value != defaults.get(key), (
                f"preset/nuscenes.yaml restates the default {section}.{key}={value}"
            )
            checked += 1
    assert checked >= 2
