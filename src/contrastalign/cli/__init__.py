"""Console entry points (``contrastalign-train``, ``-eval``, ``-viz``, ``-report``, ``-matches``)."""

from __future__ import annotations


def split_args(argv: list[str], own_args: dict) -> tuple[dict, list[str]]:
    """``(own, overrides)``: ``key=value`` arguments whose key is in ``own_args`` (a dict of
    defaults) are this tool's own; every other argument is passed on as a Hydra override."""
    own, overrides = dict(own_args), []
    for a in argv:
        key = a.split("=", 1)[0]
        if "=" in a and key in own_args:
            own[key] = a.split("=", 1)[1]
        else:
            overrides.append(a)
    return own, overrides
