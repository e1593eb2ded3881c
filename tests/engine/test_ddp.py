"""DDP through torchrun (2 gloo ranks on CPU): training + evaluation writes one run directory
(rank 0 only) whose metrics equal a 1-rank evaluation of the same checkpoint; a 2-rank
``contrastalign-eval`` equals the 1-rank one; one failing rank ends the whole job quickly, with
its error shown."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
from ca_run_helpers import TINY, assert_informative, bin_path, describe, run_cli, subprocess_env

pytestmark = pytest.mark.slow  # each torchrun job starts 2 processes: ~30-60 s on 2 shared cores

HERE = Path(__file__).resolve().parent
EVAL = [
    "eval.max_samples=4",
    "eval.batch_size=2",
    "eval.num_workers=0",
    "eval.noise=[clean,spatial:dong2023:3]",
]
# Long enough that the metrics leave their floor (ca_run_helpers.assert_informative).
TRAIN = [
    *TINY,
    "device=cpu",
    "trainer.max_steps=20",
    "trainer.lr=0.003",
    "trainer.checkpoint_every=10",
    "trainer.eval_every=10",
    "trainer.eval_samples=4",
    "trainer.progress=false",
    "logger=none",
    *EVAL,
]


def _torchrun(target: list[str], args: list[str], cwd: Path, timeout: float = 400, env_extra=None):
    env = subprocess_env()
    env.update(env_extra or {})
    t0 = time.monotonic()
    r = subprocess.run(
        [bin_path("torchrun"), "--standalone", "--nproc_per_node=2", *target, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )
    return r, time.monotonic() - t0


def _numbers(tree, prefix=""):
    """Every numeric leaf of a metrics tree, by path."""
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_numbers(v, f"{prefix}/{k}"))
        return out
    if isinstance(tree, list):
        out = {}
        for i, v in enumerate(tree):
            out.update(_numbers(v, f"{prefix}[{i}]"))
        return out
    return {prefix: tree} if isinstance(tree, (int, float)) and not isinstance(tree, bool) else {}


def _assert_same_metrics(a: dict, b: dict):
    for key in ("clean", "spatial", "temporal", "RCE"):
        na, nb = _numbers(a[key], key), _numbers(b[key], key)
        assert na.keys() == nb.keys()
        bad = [
            f"{p}: {na[p]} vs {nb[p]}"
            for p in na
            if not (na[p] == nb[p] or abs(na[p] - nb[p]) <= 1e-9 or (na[p] != na[p] and nb[p] != nb[p]))
        ]
        assert not bad, "\n".join(bad[:20])


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("ddp")
    r, seconds = _torchrun(["-m", "contrastalign.train"], TRAIN, cwd)
    assert r.returncode == 0, describe(r)
    return cwd, r, seconds


def test_two_rank_run_writes_one_run_dir(ddp_run):
    cwd, r, _ = ddp_run
    # Hydra and torchrun agree on outputs/torchrun/<TORCHELASTIC_RUN_ID>; no second directory.
    runs = [p for p in (cwd / "outputs").rglob("*") if p.is_dir() and (p / "metrics.json").exists()]
    assert len(runs) == 1, runs
    run = runs[0]
    assert run.parent == cwd / "outputs" / "torchrun"
    assert sorted(p.name for p in (cwd / "outputs").iterdir()) == ["torchrun"]
    assert sorted(p.name for p in run.parent.iterdir()) == [run.name]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best.pt", "last.pt"]
    m = json.loads((run / "metrics.json").read_text())
    assert m["run"]["world_size"] == 2 and m["run"]["steps"] == 20
    assert m["clean"]["num_samples"] == 4  # gathered from both ranks, padding removed
    assert r.stdout.count("run directory :") == 1, "only rank 0 prints the summary"


def _run_dir(cwd: Path) -> Path:
    return next(p.parent for p in (cwd / "outputs").rglob("metrics.json") if p.parent.name != "eval")


def test_two_rank_metrics_equal_one_rank_eval(ddp_run, tmp_path):
    cwd, _, _ = ddp_run
    run = _run_dir(cwd)
    ckpt = run / "checkpoints" / "last.pt"
    one = tmp_path / "one.json"
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "trainer.threads=1", f"out={one}"])
    assert r.returncode == 0, describe(r)
    trained = json.loads((run / "metrics.json").read_text())
    assert_informative(trained)
    _assert_same_metrics(trained, json.loads(one.read_text()))

    two = tmp_path / "two.json"
    r2, _ = _torchrun(
        ["-m", "contrastalign.cli.evaluate"], [f"checkpoint={ckpt}", *EVAL, f"out={two}"], cwd=tmp_path
    )
    assert r2.returncode == 0, describe(r2)
    m2 = json.loads(two.read_text())
    assert m2["run"]["world_size"] == 2
    _assert_same_metrics(m2, json.loads(one.read_text()))


def test_one_failing_rank_ends_the_job(tmp_path):
    args = [*TINY, "device=cpu", "trainer.max_steps=20", "trainer.progress=false", "logger=none"]
    t0 = time.monotonic()
    r, seconds = _torchrun(
        [str(HERE / "ddp_fail_entry.py")], [*args, f"hydra.run.dir={tmp_path}/run"], tmp_path, 300
    )
    assert r.returncode != 0, describe(r)
    out = r.stdout + r.stderr
    assert "injected failure on rank 1" in out, describe(r)
    # Bounded: startup plus a couple of steps, far below the 600 s process-group timeout.
    assert seconds < 120, f"torchrun took {seconds:.0f} s to end after a rank failed"
    assert time.monotonic() - t0 < 150
    assert not (tmp_path / "run" / "metrics.json").exists()
