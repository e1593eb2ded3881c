"""A resume keeps the rerun recording: the interrupted run's ``recording.rrd`` stays, the resumed
run writes ``recording.1.rrd`` with the same recording id (the viewer opens both as one
recording), and together they hold the loss of every step. The reference for the values is the
TensorBoard events of the same runs (another logger, read back with TensorBoard's own reader)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from ca_run_helpers import TINY, bin_path, describe, run_cli, subprocess_env
from rrd_utils import column_values

from contrastalign.config.compose import compose_config
from contrastalign.engine.build import _make_loggers
from contrastalign.engine.checkpoint import load_checkpoint
from contrastalign.viz.rerun import recording_files, recording_id_of

N = 3  # a checkpoint every N steps; the interrupt comes after the first one
TOTAL = 8 * N  # steps enough after it that a loaded machine cannot finish before the interrupt
ARGS = [
    *TINY,
    "trainer.deterministic=true",
    f"trainer.max_steps={TOTAL}",
    f"trainer.checkpoint_every={N}",
    "eval.max_samples=2",
    "trainer.progress=false",
    "logger.viz_every=0",
]
LOSS = "train/loss"  # TensorBoard's tag; rerun's entity is /train/loss


def _steps_and_values(path: Path, entity: str) -> dict[int, float]:
    steps = column_values(path, entity, "step", timeline="step")
    values = column_values(path, entity, "Scalars:scalars", timeline="step")
    return {int(s): float(v[0]) for s, v in zip(steps, values)}


def _interrupt_after_checkpoint(run_dir: Path, timeout: float = 240) -> int:
    """Ctrl-C (SIGINT) once a checkpoint exists: the run stops part-way, its loggers closed on the
    way out, as after a user's interrupt. Returns the step of the last checkpoint written (N, or a
    later multiple of N where the signal came late), the step a resume continues from."""
    ckpt = run_dir / "checkpoints" / "last.pt"
    proc = subprocess.Popen(
        [bin_path("contrastalign-train"), *ARGS, f"hydra.run.dir={run_dir}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=subprocess_env(),
        # A pytest-xdist worker ignores SIGINT, and a child inherits that (Python then installs no
        # KeyboardInterrupt handler): give the run the default disposition, as a shell would.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.monotonic()
    try:
        while not ckpt.exists():
            if proc.poll() is not None:
                pytest.fail(f"training exited ({proc.returncode}) before step {N}:\n{proc.stdout.read()}")
            if time.monotonic() - t0 > timeout:
                pytest.fail(f"no checkpoint after {timeout} s")
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode != 0, "the run finished before the interrupt; nothing to resume"
    step = int(load_checkpoint(ckpt)["step"])
    assert step % N == 0 and N <= step < TOTAL
    return step


def _tensorboard_losses(tb: Path) -> dict[int, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})
    acc.Reload()
    return {int(e.step): float(e.value) for e in acc.Scalars(LOSS)}


def test_a_resumed_run_continues_the_recording_in_a_second_file(tmp_path):
    run_dir = tmp_path / "run"
    S = _interrupt_after_checkpoint(run_dir)
    first = run_dir / "recording.rrd"
    rid = recording_id_of(first)
    assert rid is not None
    before = _steps_and_values(first, "/" + LOSS)
    assert set(range(1, S + 1)) <= set(before), sorted(before)

    r = run_cli("contrastalign-train", [*ARGS, "trainer.resume=auto", f"hydra.run.dir={run_dir}"])
    assert r.returncode == 0, describe(r)
    assert recording_files(run_dir) == [first, run_dir / "recording.1.rrd"]
    assert f"{first} {run_dir / 'recording.1.rrd'}" in r.stdout  # what the run says to open
    assert recording_id_of(run_dir / "recording.1.rrd") == rid  # one recording in the viewer
    assert _steps_and_values(first, "/" + LOSS) == before  # the first file was not touched
    after = _steps_and_values(run_dir / "recording.1.rrd", "/" + LOSS)
    assert sorted(after) == list(range(S + 1, TOTAL + 1))

    tb = _tensorboard_losses(run_dir / "tb")
    for step in range(1, TOTAL + 1):
        got = before[step] if step <= S else after[step]
        assert got == pytest.approx(tb[step], rel=1e-6), step

    # rerun's own tool merges the files by recording id: one recording holding every step.
    merged = tmp_path / "merged.rrd"
    m = subprocess.run(
        [bin_path("rerun"), "rrd", "merge", *map(str, recording_files(run_dir)), "-o", str(merged)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert m.returncode == 0, m.stderr
    assert recording_id_of(merged) == rid
    assert set(_steps_and_values(merged, "/" + LOSS)) == set(range(1, TOTAL + 1))


def test_a_fresh_run_starts_one_recording_and_removes_an_earlier_runs_parts(tmp_path):
    cfg = compose_config(["logger.tensorboard=false"])
    for name in ("recording.rrd", "recording.1.rrd", "recording.2.rrd", "recording.notes.rrd"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in recording_files(tmp_path)] == [
        "recording.rrd",
        "recording.1.rrd",
        "recording.2.rrd",
    ]
    (logger,) = _make_loggers(cfg, tmp_path, resumed=False)({})
    logger.close()
    assert [p.name for p in recording_files(tmp_path)] == ["recording.rrd"]
    assert (tmp_path / "recording.notes.rrd").exists()  # not a part of a run's recording
    # A resume of it continues in recording.1.rrd with the stored id.
    (logger,) = _make_loggers(cfg, tmp_path, resumed=True)({"rerun_recording_id": "my-run"})
    logger.close()
    assert logger.path == tmp_path / "recording.1.rrd" and recording_id_of(logger.path) == "my-run"
