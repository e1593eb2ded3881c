"""``evaluation/`` is the metric, the breakdowns, RCE and the report: it scores results it is
given and builds nothing. Every module of it is parsed (imports inside functions included) and
may import only the standard library, the third-party modules below and the ``contrastalign``
modules below: no engine, model, config, CLI, data set or data loader (DESIGN.md, "Layout")."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import contrastalign.evaluation

EVALUATION = Path(contrastalign.evaluation.__file__).parent
# Third-party modules evaluation/ may use: arrays; OmegaConf to read a run's overrides.yaml and
# matplotlib for the report's plots (both imported inside the functions that need them).
ALLOWED_THIRD_PARTY = {"numpy", "omegaconf", "matplotlib"}
# contrastalign modules evaluation/ may use: itself, the class lists, geometry and the data
# *types* (the sample dataclasses).
ALLOWED_OWN = (
    "contrastalign.evaluation",
    "contrastalign.classes",
    "contrastalign.geometry",
    "contrastalign.data.sample",
)
# What the allow-list keeps out, named so that the intent reads here (and is checked below).
FORBIDDEN_OWN = (
    "contrastalign.engine",
    "contrastalign.models",
    "contrastalign.config",
    "contrastalign.cli",
    "contrastalign.data.dataset",
    "contrastalign.data.collate",
    "contrastalign.data.workers",
    "contrastalign.data.nuscenes",
    "contrastalign.data.synthetic",
)


def imported_modules(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` (the text of ``module``), at
    any depth: ``from x import y`` gives ``x.y`` too, so that ``from contrastalign import engine``
    counts as ``contrastalign.engine``."""
    out = []
    package = module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return out


def allowed(name: str) -> bool:
    top = name.split(".", 1)[0]
    if top == "__future__" or top in sys.stdlib_module_names or top in ALLOWED_THIRD_PARTY:
        return True
    # The bare package (``from contrastalign import X`` is then judged by X).
    return name == "contrastalign" or any(name == m or name.startswith(m + ".") for m in ALLOWED_OWN)


def violations(path: Path) -> list[str]:
    module = "contrastalign.evaluation." + path.stem
    return [
        f"{path.name}:{line} imports {name}"
        for line, name in imported_modules(path.read_text(), module)
        if not allowed(name)
    ]


MODULES = sorted(EVALUATION.glob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=[p.name for p in MODULES])
def test_evaluation_imports_only_its_allowed_layers(path):
    assert violations(path) == []


def test_the_allow_list_keeps_out_the_other_layers():
    assert not any(allowed(m) or allowed(m + ".x") for m in FORBIDDEN_OWN)


def test_the_check_catches_the_old_inference_loop(tmp_path):
    """What evaluation/robustness.py and score.py imported before the loop moved to
    engine/evaluate.py (and score.py's glue to engine/score.py) is refused, imports inside
    functions and relative ones included."""
    old = tmp_path / "robustness.py"
    old.write_text(
        "import torch\n"
        "from contrastalign.data.collate import Batch\n"
        "from contrastalign.data.dataset import build_dataset\n"
        "from contrastalign.engine import distributed as dist_utils\n"
        "from contrastalign.evaluation.metrics import evaluate\n"
        "def f():\n"
        "    from contrastalign.config.compose import compose_config\n"
        "    from ..models import detector\n"
    )
    lines = {int(v.split(":")[1].split()[0]) for v in violations(old)}
    assert lines == {1, 2, 3, 4, 7, 8}  # not line 5: evaluation's own metric
    assert "robustness.py:4 imports contrastalign.engine.distributed" in violations(old)
    assert "robustness.py:8 imports contrastalign.models.detector" in violations(old)
