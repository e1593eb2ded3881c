"""Configuration faults: each exits non-zero naming the key or option and writes no run outputs,
or, for a knob the chosen fusion ignores, warns.

Single-run config errors (unknown key, wrong type, unknown group option) are tested in
``tests/cli/test_train_cli.py::test_config_errors_exit_nonzero_and_write_nothing`` and the knob
warning of a real run in ``tests/cli/test_train_outputs.py::test_knob_warning_names_knob_and_fusion``;
this file adds the sweep (multirun) paths and checks every fusion's knob list against what its
composed config actually reads.
"""

from __future__ import annotations

import subprocess
import warnings
from importlib.resources import files
from pathlib import Path

import pytest
from ca_run_helpers import TINY, describe, run_cli
from omegaconf import OmegaConf

from contrastalign.config.compose import compose_config
from contrastalign.engine.run import KNOBS, check_knobs

REPO = Path(__file__).resolve().parents[2]
SWEEPS = REPO / "sweeps"
# Bounds the cost should a regression let a job start after all.
CHEAP = [*TINY, "trainer.max_steps=1", "logger=none", "trainer.progress=false"]


def _files(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*") if p.is_file()) if path.exists() else []


def _not_hydras(path: Path) -> list[str]:
    """Files under ``path`` other than Hydra's own (``multirun.yaml``, ``.hydra/``, the job log)."""
    own = ("multirun.yaml", ".hydra", "train.log")
    return [f for f in _files(path) if not any(part in own for part in Path(f).parts)]


@pytest.mark.parametrize(
    "args, names",
    [
        # The brief's example: a misspelled sweep name fails, it never resolves to nothing.
        (["-cd", str(SWEEPS), "-cn", "robustnes"], ["Cannot find primary config 'robustnes'"]),
        (["-cd", str(REPO / "sweep"), "-cn", "robustness"], [str(REPO / "sweep"), "not found"]),
        # A bad value inside a sweep: Hydra composes every job before launching the first.
        (["-m", "fusion=concat,nope"], ["fusion/nope", "Available options in 'fusion'"]),
        (["-cd", str(SWEEPS), "-cn", "k", "fusion.typo=1"], ["fusion.typo"]),
        (["-cd", str(SWEEPS), "-cn", "tau", "tau=abc"], ["tau", "abc"]),
    ],
    ids=[
        "misspelled-sweep",
        "misspelled-sweep-folder",
        "bad-sweep-value",
        "sweep-unknown-key",
        "sweep-bad-type",
    ],
)
def test_sweep_config_errors_exit_nonzero_and_write_nothing(tmp_path, args, names):
    sweep_dir, run_dir = tmp_path / "multirun", tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*args, *CHEAP, f"hydra.sweep.dir={sweep_dir}", f"hydra.run.dir={run_dir}"],
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode != 0, describe(r)
    for name in names:
        assert name in r.stderr, describe(r)
    assert "Traceback" not in r.stderr, describe(r)
    assert "train step" not in r.stdout + r.stderr, "a job started"
    assert _not_hydras(tmp_path) == [], "a config error must not create run outputs"


# One stage-2 sweep in the default suite; the other five (~10 s each) under `make test-slow`.
@pytest.mark.parametrize(
    "name",
    [
        "robustness",
        *(pytest.param(n, marks=pytest.mark.slow) for n in ("modules", "tau", "k", "seeds", "alignment")),
    ],
)
def test_stage_two_sweep_without_its_lidar_checkpoint_fails_with_the_recipe(tmp_path, name):
    """The bench sweeps set trainer.init_from: LIDAR_PRETRAIN_CHECKPOINT (BEVFusion's two stages): forgetting the
    stage-1 checkpoint fails before training and says how to make one."""
    sweep_dir = tmp_path / "multirun"
    r = run_cli(
        "contrastalign-train",
        ["-cd", str(SWEEPS), "-cn", name, *CHEAP, f"hydra.sweep.dir={sweep_dir}"],
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 1, describe(r)
    assert "needs trainer.init_from=PATH" in r.stderr and "-cn lidar_pretrain" in r.stderr, describe(r)
    assert "Traceback" not in r.stderr, describe(r)
    assert "train step" not in r.stdout + r.stderr, "a job started"
    assert _not_hydras(tmp_path) == [], "nothing but Hydra's own files may be written"


def test_make_sweep_rejects_an_unknown_name():
    r = subprocess.run(
        ["make", "-s", "-o", "install", "sweep", "NAME=robustnes"], cwd=REPO, capture_output=True, text=True
    )
    assert r.returncode == 2, r.stderr
    assert (
        "no sweep named 'robustnes'; choose one of: alignment k modules robustness seeds tau" in r.stderr
    ), r.stderr


FUSIONS = sorted(
    p.name.removesuffix(".yaml")
    for p in files("contrastalign.conf").joinpath("fusion").iterdir()
    if p.name.endswith(".yaml")
)
# Values other than every default (tau 0.1, k 8, temperature 0.1).
OTHER_VALUE = {"tau": 0.3, "k": 5, "temperature": 0.25}
MODEL_GROUPS = ("backbone", "view_transform", "lidar", "fusion", "head")


def _model_sections(cfg) -> dict:
    return {g: OmegaConf.to_container(cfg[g], resolve=True) for g in MODEL_GROUPS if g in cfg}


@pytest.mark.parametrize("fusion", FUSIONS)
def test_knob_warning_matches_what_the_composed_model_reads(fusion):
    """Reference: a knob is read when changing it changes a resolved model section; the CLIs must
    warn exactly for the knobs that are not read (DESIGN.md: never silently accepted)."""
    base = _model_sections(compose_config([f"fusion={fusion}"]))
    for knob in KNOBS:
        override = f"{knob}={OTHER_VALUE[knob]}"
        cfg = compose_config([f"fusion={fusion}", override])
        read = _model_sections(cfg) != base
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            msgs = check_knobs(cfg, [f"fusion={fusion}", override])
        shown = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
        if read:
            assert msgs == [] and shown == [], f"{fusion} reads {knob} but the CLI warns: {msgs}"
        else:
            assert len(msgs) == 1 and shown == msgs, f"{fusion} ignores {knob}, expected one warning: {msgs}"
            assert f"override '{override}' is ignored by the chosen fusion" in msgs[0]


@pytest.mark.slow
def test_joblib_sweep_runs_with_dataloader_workers(tmp_path):
    """``hydra/launcher=joblib`` jobs start DataLoader workers (loky's default start method
    cannot) and each finishes with its metrics."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    sweep_dir = tmp_path / "multirun"
    cheap = [a for a in CHEAP if not a.startswith(("trainer.threads", "trainer.num_workers"))]
    r = run_cli(
        "contrastalign-train",
        [
            "-m",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
            "fusion=lidar_only,concat",
            *cheap,
            "trainer.threads=0",
            "trainer.num_workers=1",
            "eval.num_workers=1",
            f"hydra.sweep.dir={sweep_dir}",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert r.returncode == 0, describe(r)
    assert sorted(p.parent.name for p in sweep_dir.glob("*/metrics.json")) == ["0", "1"], describe(r)


def test_launcher_threads_split_the_cores():
    from contrastalign.engine.run import launcher_threads

    assert launcher_threads(None, 2) == 0  # no parallel launcher: torch's default
    assert launcher_threads(2, 2) == 1
    assert launcher_threads(3, 16) == 5
    assert launcher_threads(8, 2) == 1  # never 0 threads
    assert launcher_threads(-1, 4) == 1  # joblib -1: all cores, one job each
    assert launcher_threads(-2, 4) == 1  # -2: 3 jobs on 4 cores


def test_sweeps_run_from_any_directory_with_an_installed_package(tmp_path):
    """The README's path for a pip-installed package: -cd to a sweeps folder outside the working
    directory; the sweep composes from the installed package's config."""
    import shutil

    copy = tmp_path / "my_sweeps"
    shutil.copytree(SWEEPS, copy)
    work = tmp_path / "work"
    work.mkdir()
    r = run_cli(
        "contrastalign-train", ["-cd", str(copy), "-cn", "tau", "--cfg", "job"], cwd=work, timeout=120
    )
    assert r.returncode == 0, describe(r)
    assert (
        "contrastalign.models.fusion.contrastalign.ContrastAlignFusion" in r.stdout
        and "num_train: 800" in r.stdout
    )
