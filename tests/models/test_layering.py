"""``models/`` builds modules from their arguments: it never reaches up into the engine, the CLIs,
the evaluation or the config schemas (which read the models' constructors, not the reverse;
``config.choices`` is a module of enums with no imports of the library). Every module is parsed,
imports inside functions included (docs/architecture.md, "Layout")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import contrastalign.models

MODELS = Path(contrastalign.models.__file__).parent
FORBIDDEN = ("contrastalign.engine", "contrastalign.cli", "contrastalign.evaluation", "contrastalign.api")


def _imported_modules():
    spec = importlib.util.spec_from_file_location(
        "evaluation_layering", Path(__file__).parents[1] / "evaluation" / "test_layering.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.imported_modules


def test_models_import_no_engine_cli_evaluation_or_schema():
    imported_modules = _imported_modules()
    bad = []
    for path in sorted(MODELS.rglob("*.py")):
        name = "contrastalign." + ".".join(path.relative_to(MODELS.parent).with_suffix("").parts)
        for line, mod in imported_modules(path.read_text(), name):
            config_schema = mod.startswith("contrastalign.config") and not mod.startswith(
                "contrastalign.config.choices"
            )
            if mod.startswith(FORBIDDEN) or config_schema:
                bad.append(f"{path.relative_to(MODELS.parent)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_the_check_would_catch_an_engine_import():
    imported_modules = _imported_modules()
    found = imported_modules(
        "from contrastalign.engine.checkpoint import CheckpointError\n", "contrastalign.models.x"
    )
    assert any(m.startswith(FORBIDDEN) for _, m in found)
