"""Every third-party module the package imports is a declared dependency (PyYAML was imported
but not declared), the version is single-sourced, and the install instructions say how to get
the CPU build of torch on a machine without the local wheel."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import contrastalign

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "src" / "contrastalign"


def _imported_top_level() -> dict[str, str]:
    """Top-level module -> a file importing it, for every import in src/contrastalign."""
    out: dict[str, str] = {}
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for n in names:
                out.setdefault(n.split(".")[0], str(path.relative_to(REPO)))
    return out


def _declared() -> set[str]:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    deps = list(meta["dependencies"])
    return {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower().replace("_", "-") for d in deps}


def test_every_imported_module_is_a_declared_dependency():
    dists = importlib.metadata.packages_distributions()
    declared = _declared()
    undeclared = {}
    for module, where in _imported_top_level().items():
        if module in sys.stdlib_module_names or module in ("contrastalign", "__future__"):
            continue
        names = {d.lower().replace("_", "-") for d in dists.get(module, [module])}
        # hydra and omegaconf come as hydra-core and omegaconf; rerun as rerun-sdk.
        if not names & declared:
            undeclared[module] = (sorted(names), where)
    assert not undeclared, f"imported but not declared in pyproject.toml dependencies: {undeclared}"


def test_yaml_is_read_with_omegaconf_not_pyyaml():
    assert "yaml" not in _imported_top_level()


def test_version_is_single_sourced():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "contrastalign.__version__"}
    assert contrastalign.__version__ == importlib.metadata.version("contrastalign")


def test_install_docs_give_the_cpu_build_of_torch():
    readme = (REPO / "README.md").read_text()
    assert "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu" in readme
    # make install TORCH_INDEX=... passes the index to pip (dry run: the commands, none run).
    r = subprocess.run(
        ["make", "-n", "-B", "install", "TORCH_INDEX=https://download.pytorch.org/whl/cpu"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if "torch==2.13.0" in x)
    assert "--index-url https://download.pytorch.org/whl/cpu" in line
    plain = subprocess.run(["make", "-n", "-B", "install"], cwd=REPO, capture_output=True, text=True)
    assert "--index-url" not in plain.stdout  # the local wheel, found by pip's own configuration
