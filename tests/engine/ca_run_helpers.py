"""Shared by tests/engine and tests/cli: tiny run settings, CLI subprocesses, a cached trained run.

The tiny settings shrink the demo preset (images 64x176, a 1.6 m BEV grid, 8 training and 4
validation samples, one thread) so a whole ``contrastalign-train`` run takes seconds.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

# Sizes only: every test adds what it checks (steps, logging, evaluation).
TINY = [
    "data.num_train=8",
    "data.num_val=4",
    "eval.max_samples=4",
    "eval.batch_size=2",
    "eval.num_workers=0",
    "eval.noise=[clean]",
    "trainer.threads=1",
    "trainer.num_workers=0",
    "trainer.log_every=1",
    "image.height=64",
    "image.width=176",
    "grid.xbound=[-51.2,51.2,1.6]",
    "grid.ybound=[-51.2,51.2,1.6]",
    "grid.dbound=[1.0,52.0,2.0]",
]


def bin_path(name: str) -> str:
    """A console script of this environment (``contrastalign-train``, ``rerun``, ``torchrun``)."""
    exe = Path(sys.executable).with_name(name)
    found = str(exe) if exe.exists() else shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name} is not installed next to {sys.executable}; run `make install`")
    return found


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    # One thread per process (the test machine has 2 shared cores) and no analytics traffic.
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", RERUN_ANALYTICS="0", HYDRA_FULL_ERROR="0")
    for k in ("RANK", "LOCAL_RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT", "TORCHELASTIC_RUN_ID"):
        env.pop(k, None)
    return env


def run_cli(name: str, args: list[str], cwd: str | Path | None = None, timeout: float = 300):
    """Run a console script to completion; ``CompletedProcess`` with text stdout/stderr."""
    return subprocess.run(
        [bin_path(name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=subprocess_env(),
    )


def describe(r: subprocess.CompletedProcess) -> str:
    """Failure context for asserts: the exit status and the tail of both streams."""
    return f"exit {r.returncode}\n--- stdout ---\n{r.stdout[-4000:]}\n--- stderr ---\n{r.stderr[-4000:]}"


# The shared trained run (``trained_run``): 40 steps at 3x the paper's max lr, checkpoints and
# evaluations every 20. Fewer steps can leave every metric at its floor (mAP 0, TP errors 1), and
# then comparing two evaluations would prove nothing (``assert_informative`` checks). 20 steps
# were enough on an AVX-512 machine and not on an AVX2 one (other float rounding, other model):
# 40 left the floor on both.
TRAINED_STEPS = 40
TRAINED_EVERY = 20
TRAINED_ARGS = [
    *TINY,
    f"trainer.max_steps={TRAINED_STEPS}",
    "trainer.lr=0.003",
    f"trainer.checkpoint_every={TRAINED_EVERY}",
    f"trainer.eval_every={TRAINED_EVERY}",
    "trainer.eval_samples=4",
    "logger.rerun_frames=2",
    f"logger.viz_every={TRAINED_EVERY}",
    "eval.noise=[clean,spatial:dong2023:3]",
]

_TRAINED: dict[tuple, tuple[Path, subprocess.CompletedProcess]] = {}


def trained_run(base: Path, extra: tuple[str, ...] = ()) -> tuple[Path, subprocess.CompletedProcess]:
    """A finished tiny run (``TRAINED_ARGS``, TensorBoard + rerun), trained once per ``extra``
    per test session and shared by the output, logging and evaluation tests."""
    key = tuple(extra)
    if key not in _TRAINED:
        run_dir = base / f"run{len(_TRAINED)}"
        r = run_cli("contrastalign-train", [*TRAINED_ARGS, f"hydra.run.dir={run_dir}", *extra])
        assert r.returncode == 0, describe(r)
        _TRAINED[key] = (run_dir, r)
    return _TRAINED[key]


def assert_informative(metrics: dict) -> None:
    """Fail when a metrics.json sits at its floor (mAP 0 and every TP error 1): two such files
    are equal whatever the predictions were."""
    clean = metrics["clean"]
    errors = [v for v in clean["tp_errors"].values() if v == v]
    assert clean["mAP"] > 0 or any(v != 1.0 for v in errors), (
        "the evaluated model predicts nothing near any GT box, so equal metrics would not show equal "
        "predictions; train the test model longer"
    )
