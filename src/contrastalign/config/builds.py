"""Structured configs generated from constructors: the constructor is the schema.

``builds(ImageEncoder, also=(TinyResNet,), arch=Arch.tiny)`` returns a dataclass with
``_target_`` (the class's import path) and one field per keyword parameter of the constructor
(and of the classes in ``also``, whose parameters the constructor forwards through ``**kwargs``),
typed from the annotations and defaulting to the constructor's defaults. Hydra then checks
every override against it: an unknown key or a value of the wrong type fails at composition,
naming the key. The group YAMLs hold only what differs from these defaults, plus interpolations
of the shared grid and knobs.

A small in-house helper rather than hydra-zen's ``builds(..., populate_full_signature=True)``:
it needs no new pinned dependency beside hydra-core 1.3.8, and it maps this library's
annotations exactly (``Sequence[float]`` -> ``list[float]``, a ``StrEnum`` stays an enum so a
misspelled choice fails at composition) and it records the class built (``TARGET``), which
``config/ranges.py`` uses to find a field's range.
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

from omegaconf import MISSING

__all__ = ["builds", "default_of"]

_SCALARS = (int, float, bool, str)


def _schema_type(tp: Any) -> Any:
    """The OmegaConf-supported type of an annotation (``Any`` where none fits)."""
    if tp in _SCALARS or (isinstance(tp, type) and issubclass(tp, enum.Enum)):
        return tp
    if dataclasses.is_dataclass(tp):
        return tp
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and len(args) == 2:
            inner = _schema_type(rest[0])
            return Any if inner is Any else inner | None
        return Any
    if origin in (list, tuple, Sequence):
        elems = {a for a in args if a is not Ellipsis}
        elem = _schema_type(elems.pop()) if len(elems) == 1 else Any
        return list[elem]
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        return dict[str, Any]
    return Any


def _field(tp: Any, default: Any) -> tuple[Any, dataclasses.Field]:
    if default is inspect.Parameter.empty:
        return tp, dataclasses.field(default=MISSING)
    if isinstance(default, tuple | list):
        value = list(default)
        return tp, dataclasses.field(default_factory=lambda: list(value))
    if isinstance(default, str) and isinstance(tp, type) and issubclass(tp, enum.Enum):
        default = tp(default)
    if dataclasses.is_dataclass(default):
        return tp, dataclasses.field(default_factory=lambda: dataclasses.replace(default))
    return tp, dataclasses.field(default=default)


def _parameters(cls: type) -> list[tuple[str, Any, Any]]:
    """``(name, annotation, default)`` of each keyword parameter of ``cls.__init__``, and, where
    it takes ``**kwargs``, of the first base class of this library that defines ``__init__``
    (a subclass that forwards its base's parameters: ``DepthLSSTransform(**kwargs)``)."""
    out, seen = [], set()
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        if klass is not cls and not klass.__module__.startswith("contrastalign."):
            break
        init = klass.__init__
        hints = typing.get_type_hints(init)
        forwards = False
        for p in inspect.signature(init).parameters.values():
            forwards |= p.kind == p.VAR_KEYWORD
            if (
                p.name == "self"
                or p.name in seen
                or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD, p.POSITIONAL_ONLY)
            ):
                continue
            seen.add(p.name)
            out.append((p.name, hints.get(p.name, Any), p.default))
        if not forwards:
            break
    return out


def default_of(cls: type, name: str) -> Any:
    """The default of ``cls``'s constructor parameter ``name`` (a tuple comes back as a list)."""
    for pname, _, default in _parameters(cls):
        if pname == name:
            if default is inspect.Parameter.empty:
                raise KeyError(f"{cls.__qualname__}({name}) has no default")
            return list(default) if isinstance(default, tuple) else default
    raise KeyError(f"{cls.__qualname__} has no parameter {name!r}")


def builds(
    target: type,
    *,
    name: str | None = None,
    also: Sequence[type] = (),
    exclude: Sequence[str] = (),
    types_: Mapping[str, Any] | None = None,
    bases: tuple[type, ...] = (),
    with_target: bool = True,
    **fixed: Any,
) -> type:
    """A dataclass schema of ``target``'s constructor.

    Args:
        target: the class ``hydra.utils.instantiate`` builds (its import path is ``_target_``).
        name: the dataclass's name (default ``<Target>Config``).
        also: classes whose keyword parameters ``target`` forwards through ``**kwargs``.
        exclude: parameters the caller passes itself (``in_channels`` from the detector).
        types_: field types that replace the annotation's (a nested schema for a mapping).
        with_target: False for a nested mapping of keyword arguments (no ``_target_``).
        bases: schemas this one extends (their ranges apply too, ``config/ranges.py``).
        fixed: defaults of this config option that are not the constructor's own (``arch``).
    """
    seen: dict[str, tuple[Any, dataclasses.Field]] = {}
    for cls in (target, *also):
        for pname, ann, default in _parameters(cls):
            if pname in exclude or pname in seen:
                continue
            tp = (types_ or {}).get(pname, _schema_type(ann))
            seen[pname] = _field(tp, fixed.get(pname, default))
    unknown = set(fixed) - set(seen)
    if unknown:
        raise TypeError(f"builds({target.__qualname__}): {sorted(unknown)} are not constructor parameters")
    path = f"{target.__module__}.{target.__qualname__}"
    fields = [("_target_", str, dataclasses.field(default=path))] if with_target else []
    fields += [(n, tp, f) for n, (tp, f) in seen.items()]
    schema = dataclasses.make_dataclass(name or f"{target.__name__}Config", fields, bases=bases)
    schema.__module__ = inspect.currentframe().f_back.f_globals["__name__"]  # the group's module
    schema.TARGET = target
    schema.__doc__ = f"Generated from ``{path}``'s constructor."
    return schema
