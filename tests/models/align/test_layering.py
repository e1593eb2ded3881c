"""``models/align/`` is one package with one job: it reads a batch's told calibration, images,
points and ego motion, and returns a calibration. It imports no other part of the detector
(camera, LiDAR, fusion, heads), nor the engine, CLIs, evaluation or config schemas; the detector
calls it, not the reverse. Every module is parsed, imports inside functions included."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import contrastalign.models.align

ALIGN = Path(contrastalign.models.align.__file__).parent
ALLOWED = (
    "contrastalign.models.align",
    "contrastalign.geometry",
    "contrastalign.data.ego_motion",
    "contrastalign.classes",
    "contrastalign.config.choices",
)


def _imported_modules():
    spec = importlib.util.spec_from_file_location(
        "evaluation_layering", Path(__file__).parents[2] / "evaluation" / "test_layering.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.imported_modules


def test_align_imports_only_its_own_package_and_the_shared_basics():
    imported = _imported_modules()
    bad = []
    for path in sorted(ALIGN.rglob("*.py")):
        name = (
            "contrastalign.models.align." + path.stem
            if path.stem != "__init__"
            else "contrastalign.models.align"
        )
        for line, mod in imported(path.read_text(), name):
            if mod.startswith("contrastalign") and not mod.startswith(ALLOWED):
                bad.append(f"{path.name}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_the_detector_calls_the_stage():
    src = (ALIGN.parent / "detector.py").read_text()
    assert "from contrastalign.models.align import" in src


def test_the_check_would_catch_a_fusion_import():
    found = _imported_modules()(
        "from contrastalign.models.fusion.concat import ConcatFusion\n", "contrastalign.models.align.x"
    )
    assert any(not m.startswith(ALLOWED) for _, m in found)
