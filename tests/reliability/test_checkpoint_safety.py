"""Checkpoint safety: every ``torch.load`` in the package uses ``weights_only=True``; a file that
carries arbitrary pickled objects is refused by both CLIs without running its payload; weights of
another model variant are refused with the key diff.

The loader-level versions are in ``tests/engine/test_checkpoint.py``
(``test_pickled_object_is_refused_not_executed``, ``test_other_variant_is_refused_with_key_diff``,
``test_truncated_checkpoint_is_refused``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch
from ca_run_helpers import TINY, describe, run_cli
from omegaconf import OmegaConf

from contrastalign.config.compose import compose_config
from contrastalign.engine.checkpoint import save_checkpoint
from contrastalign.models.detector import build_detector

SRC = Path(__file__).resolve().parents[2] / "src" / "contrastalign"


def _torch_load_calls(tree: ast.AST) -> list[ast.Call]:
    """Calls of ``torch.load`` in a module, however torch or load was imported."""
    torch_names, load_names = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            torch_names |= {a.asname or a.name for a in node.names if a.name == "torch"}
        elif isinstance(node, ast.ImportFrom) and node.module in ("torch", "torch.serialization"):
            load_names |= {a.asname or a.name for a in node.names if a.name == "load"}
    calls = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr == "load":
            base = f.value
            if (isinstance(base, ast.Name) and base.id in torch_names) or (
                isinstance(base, ast.Attribute)
                and base.attr == "serialization"
                and isinstance(base.value, ast.Name)
                and base.value.id in torch_names
            ):
                calls.append(node)
        elif isinstance(f, ast.Name) and f.id in load_names:
            calls.append(node)
    return calls


def test_every_torch_load_in_the_package_uses_weights_only():
    found, bad = [], []
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text()
        for call in _torch_load_calls(ast.parse(text, filename=str(path))):
            where = f"{path.relative_to(SRC.parent)}:{call.lineno}"
            found.append(where)
            kw = {k.arg: k.value for k in call.keywords}
            value = kw.get("weights_only")
            if not (isinstance(value, ast.Constant) and value.value is True):
                bad.append(where)
        # No other way to unpickle arbitrary objects either.
        for needle in ("pickle.load(", "pickle.loads(", "weights_only=False", "dill.load"):
            assert needle not in text, f"{path.relative_to(SRC.parent)} uses {needle}"
    assert found, "no torch.load call found: the scan is broken (engine/checkpoint.py has one)"
    assert not bad, f"torch.load without weights_only=True at {bad}"


def test_the_scan_catches_an_unsafe_call():
    """The scanner itself, on hand-written code (an independent check that it is not vacuous)."""
    code = (
        "import torch as T\nfrom torch import load as L\n"
        "T.load('a')\nL('b', weights_only=True)\nT.serialization.load('c', weights_only=False)\n"
    )
    calls = _torch_load_calls(ast.parse(code))
    assert [c.lineno for c in calls] == [3, 4, 5]


class _Payload:
    """Unpickling this creates a marker file: proof that the loader ran it."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def evil_checkpoint(tmp_path):
    marker = tmp_path / "payload-ran"
    path = tmp_path / "evil" / "checkpoints" / "last.pt"
    path.parent.mkdir(parents=True)
    torch.save({"model": {"w": torch.zeros(2)}, "step": 3, "hook": _Payload(marker)}, path)
    return path, marker


@pytest.mark.parametrize("cli", ["contrastalign-eval", "contrastalign-train"])
def test_a_checkpoint_carrying_code_is_refused_by_the_clis(tmp_path, evil_checkpoint, cli):
    path, marker = evil_checkpoint
    run_dir = tmp_path / "run"
    args = (
        [f"checkpoint={path}"]
        if cli == "contrastalign-eval"
        else [*TINY, "logger=none", f"trainer.resume={path}", f"hydra.run.dir={run_dir}"]
    )
    r = run_cli(cli, args, timeout=120)
    assert r.returncode == 1, describe(r)
    assert f"{cli}: error: checkpoint {path} was refused by torch.load(weights_only=True)" in r.stderr, (
        describe(r)
    )
    assert "will not be unpickled" in r.stderr and "Traceback" not in r.stderr
    assert not marker.exists(), "the checkpoint's payload was executed"
    assert not (path.parent.parent / "eval").exists() and not (run_dir / "checkpoints").exists()
    # Control: the payload is live, an unsafe load does run it.
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_weights_of_another_variant_are_refused_by_eval_with_the_key_diff(tmp_path):
    """A checkpoint whose config says concat but whose weights are lidar_only's (a renamed or
    mixed-up file): evaluation refuses it and names what differs."""
    overrides = [*TINY, "fusion=concat"]
    cfg = compose_config(overrides)
    torch.manual_seed(0)
    lidar_only = build_detector(compose_config([*TINY, "fusion=lidar_only"]))
    concat_keys = set(build_detector(cfg).state_dict())
    missing = sorted(concat_keys - set(lidar_only.state_dict()))
    state = {
        "format_version": 1,
        "model": lidar_only.state_dict(),
        "step": 1,
        "config": OmegaConf.to_yaml(cfg, resolve=True),
        "overrides": overrides,
    }
    ckpt = save_checkpoint(state, tmp_path / "run" / "checkpoints" / "last.pt")
    out = tmp_path / "m.json"
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", "trainer.threads=1", f"out={out}"], timeout=180)
    assert r.returncode == 1, describe(r)
    assert f"checkpoint {ckpt} does not fit this model (another model variant or config?)" in r.stderr
    line = next(x for x in r.stderr.splitlines() if "missing keys" in x)
    for top in sorted({k.split(".")[0] for k in missing}):
        n = sum(k.split(".")[0] == top for k in missing)
        assert f"{top}.* ({n})" in line, line
    assert "shape mismatches" in r.stderr and "fusion.fuser.0.weight" in r.stderr  # ConvFuser width
    assert not out.exists() and "Traceback" not in r.stderr
