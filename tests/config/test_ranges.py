"""Every numeric field of every schema has a range (or is listed as having none), and every
default config and preset composes within its ranges."""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import typing

import pytest

import contrastalign.config as pkg
from contrastalign.config.compose import compose_config
from contrastalign.config.ranges import BY_NAME, NO_RANGE, RANGES, Range, _ranges_of


def _schemas() -> list[type]:
    out = []
    for info in pkgutil.iter_modules(pkg.__path__):
        m = importlib.import_module(f"{pkg.__name__}.{info.name}")
        out += [
            o
            for o in vars(m).values()
            if dataclasses.is_dataclass(o)
            and isinstance(o, type)
            and o.__module__ == m.__name__
            and o is not Range
        ]
    return out


def _scalar_numeric(t: type) -> list[str]:
    hints = typing.get_type_hints(t)
    names = []
    for f in dataclasses.fields(t):
        h = hints[f.name]
        if typing.get_origin(h) in (list, dict):
            continue  # list ranges, where they mean something, apply element-wise (RANGES)
        args = [a for a in (typing.get_args(h) or (h,)) if a is not type(None)]
        if any(a in (int, float) for a in args):
            names.append(f.name)
    return names


def test_every_scalar_numeric_field_has_a_range():
    missing = [
        f"{t.__name__}.{name}" for t in _schemas() for name in _scalar_numeric(t) if name not in _ranges_of(t)
    ]
    assert not missing, f"give these fields a range in config/ranges.py RANGES: {missing}"
    assert all(isinstance(r, Range) for table in RANGES.values() for r in table.values())
    assert all(k.split(".")[0].endswith("Config") or " " in k for k in NO_RANGE)  # list fields, documented


def test_every_range_names_a_real_field():
    every = {f.name for t in _schemas() for f in dataclasses.fields(t)}
    assert set(BY_NAME) <= every, f"BY_NAME names no field: {sorted(set(BY_NAME) - every)}"
    for t, table in RANGES.items():
        fields = {f.name for f in dataclasses.fields(t)}
        assert set(table) <= fields, f"{t.__name__}: {sorted(set(table) - fields)} are not fields"


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["preset=bench"],
        ["preset=nuscenes", "data=nuscenes", "data.root=/x"],
        ["fusion=contrastalign"],
        ["fusion=contrastalign_local", "preset=bench"],
        ["fusion=graphbev"],
        ["fusion=instances_only", "head=centerpoint"],
        ["backbone=swin_t"],
        ["noise=temporal"],
    ],
)
def test_defaults_and_presets_are_in_range(overrides):
    compose_config(overrides)  # raises ConfigError otherwise


def test_range_text():
    assert str(Range(0, 1, hi_open=True)) == "[0, 1)" and str(Range(lo=1)) == ">= 1"
    assert (
        str(Range(lo=0, lo_open=True)) == "> 0" and 0.5 in Range(0, 1) and 1 not in Range(0, 1, hi_open=True)
    )
    assert float("nan") not in Range(lo=0) and True not in Range(lo=0)
