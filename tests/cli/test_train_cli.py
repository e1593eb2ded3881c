"""``contrastalign-train`` fails early and clearly: config errors, an output directory that
cannot be created, a truncated checkpoint to resume from. Nothing is left in the run directory."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from ca_run_helpers import TINY, describe, run_cli

from contrastalign.cli import check_run_dir_override

FAST = [*TINY, "trainer.max_steps=1", "logger=none", "trainer.progress=false"]


def _files(run_dir: Path) -> list[str]:
    return sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*")) if run_dir.exists() else []


@pytest.mark.parametrize(
    "override, names",
    [
        ("fusion.typo=1", ["typo", "fusion.typo"]),  # unknown key
        ("tau=abc", ["tau", "abc"]),  # wrong type
        ("trainer.max_steps=many", ["trainer.max_steps", "many"]),
        ("fusion=nope", ["fusion", "nope"]),  # unknown group option
    ],
)
def test_config_errors_exit_nonzero_and_write_nothing(tmp_path, override, names):
    run_dir = tmp_path / "run"
    r = run_cli("contrastalign-train", [*FAST, override, f"hydra.run.dir={run_dir}"], timeout=120)
    assert r.returncode != 0, describe(r)
    for name in names:
        assert name in r.stderr, describe(r)
    assert "Traceback" not in r.stderr
    assert _files(run_dir) == [], "a config error must not create run outputs"


def test_run_dir_under_a_file_fails_before_training(tmp_path):
    blocker = tmp_path / "somefile"
    blocker.write_text("not a directory")
    r = run_cli("contrastalign-train", [*FAST, f"hydra.run.dir={blocker}/sub"], timeout=120)
    assert r.returncode != 0
    assert f"output directory {blocker}/sub cannot be created" in r.stderr, describe(r)
    assert "is a file, not a directory" in r.stderr and "hydra.run.dir" in r.stderr
    assert "Traceback" not in r.stderr and "train step" not in r.stderr


def test_run_dir_check_probes_without_creating(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_run_dir_override([f"hydra.run.dir={target}"]) is None
    assert not (tmp_path / "a").exists() and list(tmp_path.iterdir()) == []
    # Options that do not run a job, and interpolated paths, are left to Hydra.
    assert check_run_dir_override(["--cfg", "job", "hydra.run.dir=/proc/x/y"]) is None
    assert check_run_dir_override(["hydra.run.dir=${oc.env:HOME}/x"]) is None


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc (read-only even for root)")
def test_run_dir_in_read_only_place_is_reported():
    # /proc refuses new directories even for root, where chmod-based read-only dirs do not.
    err = check_run_dir_override(["hydra.run.dir=/proc/contrastalign-test/run"])
    assert err is not None and "cannot be created in /proc" in err and "hydra.run.dir" in err


def test_unwritable_existing_run_dir_is_reported(tmp_path, monkeypatch):
    # check_output_dir (what train() runs before building anything) on a directory whose
    # writes fail; simulated, because root can write to a chmod 0555 directory.
    import builtins

    from contrastalign.engine.run import check_output_dir

    real_open = builtins.open

    def deny(path, *a, **k):
        if str(path).endswith(".write_probe"):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", deny)
    with pytest.raises(
        OSError, match=r"is not writable \(Permission denied\); choose another with hydra.run.dir"
    ):
        check_output_dir(tmp_path)


def test_resume_from_truncated_checkpoint_exits_with_message(tmp_path, tiny_run):
    bad = tmp_path / "cut.pt"
    data = (tiny_run[0] / "checkpoints" / "last.pt").read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train", [*FAST, f"trainer.resume={bad}", f"hydra.run.dir={run_dir}"], timeout=120
    )
    assert r.returncode == 1, describe(r)
    assert f"contrastalign-train: error: checkpoint {bad} is truncated or corrupt" in r.stderr, describe(r)
    assert "use the previous checkpoint" in r.stderr
    assert "Traceback" not in r.stderr
    assert [f for f in _files(run_dir) if not f.startswith(".hydra")] in ([], ["train.log"])


def test_init_from_a_missing_checkpoint_exits_with_message(tmp_path):
    missing = tmp_path / "nope.pt"
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*FAST, f"trainer.init_from={missing}", f"hydra.run.dir={run_dir}"],
        timeout=120,
    )
    assert r.returncode == 1, describe(r)
    assert f"contrastalign-train: error: checkpoint {missing} does not exist" in r.stderr, describe(r)
    assert "Traceback" not in r.stderr


def test_init_from_a_finished_run_loads_every_tensor(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*FAST, "fusion=lidar_only", f"trainer.init_from={ckpt}", f"hydra.run.dir={run_dir}"],
        timeout=300,
    )
    assert r.returncode == 0, describe(r)
    # A concat checkpoint into a LiDAR-only model: the LiDAR branch and the head load; the
    # fuser's conv (camera + LiDAR inputs there) keeps its fresh init.
    line = next(x for x in r.stdout.splitlines() if x.startswith("trainer.init_from="))
    assert "0 new (none)" in line and "1 of another shape (fusion.fuser.0.weight:" in line, line
    assert (run_dir / "metrics.json").is_file()


def test_init_camera_from_loads_the_camera_branch_of_a_finished_run(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*FAST, f"trainer.init_camera_from={ckpt}", f"hydra.run.dir={run_dir}"],
        timeout=300,
    )
    assert r.returncode == 0, describe(r)
    line = next(x for x in r.stdout.splitlines() if x.startswith("trainer.init_camera_from="))
    n_camera = sum(
        k.startswith(("image_encoder.", "view_transform."))
        for k in torch.load(ckpt, weights_only=True)["model"]
    )
    assert f": {n_camera} tensors of the camera branch (image_encoder, view_transform) loaded" in line, line
    assert (run_dir / "metrics.json").is_file()


def test_init_camera_from_into_a_model_without_a_camera_exits_with_message(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    run_dir = tmp_path / "run"
    r = run_cli(
        "contrastalign-train",
        [*FAST, "fusion=lidar_only", f"trainer.init_camera_from={ckpt}", f"hydra.run.dir={run_dir}"],
        timeout=300,
    )
    assert r.returncode == 1, describe(r)
    assert "this model has no camera branch" in r.stderr and "drop trainer.init_camera_from" in r.stderr, (
        describe(r)
    )
    assert "Traceback" not in r.stderr
    assert not (run_dir / "checkpoints").exists()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "trainer.init_fuser=lidar",
            "trainer.init_fuser=lidar starts the fuser from a LiDAR-only checkpoint and needs trainer.init_from=PATH",
        ),
        # A misspelled choice fails at composition (config/choices.py), listing the allowed values.
        ("trainer.init_fuser=lidr", "Invalid value 'lidr', expected one of [fresh, lidar]"),
    ],
)
def test_init_fuser_without_init_from_or_misspelled_exits_with_message(tmp_path, override, message):
    run_dir = tmp_path / "run"
    r = run_cli("contrastalign-train", [*FAST, override, f"hydra.run.dir={run_dir}"], timeout=120)
    assert r.returncode == 1, describe(r)
    assert message in r.stderr, describe(r)
    if "lidr" not in override:
        assert f"contrastalign-train: error: {message}" in r.stderr, describe(r)
    assert "Traceback" not in r.stderr
    assert not (run_dir / "checkpoints").exists()
