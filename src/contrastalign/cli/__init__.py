"""Console entry points (``contrastalign-train``, ``-eval``, ``-viz``, ``-report``, ``-matches``,
``-score``, ``-calib``)."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path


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


def tool_args(argv: list[str] | None, doc: str, own_args: dict, prog: str, required: str | None = None):
    """``(own, overrides)`` of a ``key=value`` tool (``split_args``), or the exit code where it
    should stop: 0 after printing ``doc`` for ``-h``/``--help``, 2 when the ``required`` argument
    is missing (said on stderr)."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(doc)
        return 0
    own, overrides = split_args(argv, own_args)
    if required and not own[required]:
        print(f"{prog}: {required}=PATH is required (see --help)", file=sys.stderr)
        return 2
    return own, overrides


# Hydra options after which no job runs, or the run directory is not used.
_NO_RUN_DIR = {"-m", "--multirun", "-h", "--help", "--hydra-help", "-c", "--cfg", "-i", "--info", "-sc"}


def check_run_dir_override(argv: list[str]) -> str | None:
    """The error for an explicit ``hydra.run.dir=PATH`` (or, with ``-m``, ``hydra.sweep.dir=PATH``)
    that cannot be created, else None.

    Hydra would fail on it too, but only with a bare traceback of its ``mkdir``. Nothing is
    created: writability is probed with a temporary directory in the nearest existing ancestor.
    """
    multirun = bool({"-m", "--multirun"} & set(argv))
    if (_NO_RUN_DIR - {"-m", "--multirun"}) & set(argv) or any(
        a.startswith("--shell-completion") for a in argv
    ):
        return None
    key = "hydra.sweep.dir=" if multirun else "hydra.run.dir="
    dirs = [a.split("=", 1)[1] for a in argv if a.startswith(key)]
    if not dirs or "${" in dirs[-1]:
        return None
    path = Path(dirs[-1]).expanduser().absolute()
    if path.is_dir():
        return None
    what = f"choose another with {key}..."
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"output directory {path} cannot be created: {ancestor} is a file, not a directory; {what}"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".contrastalign-probe-", dir=ancestor))
    except OSError as e:
        return f"output directory {path} cannot be created in {ancestor} ({e.strerror or e}); {what}"
    return None
