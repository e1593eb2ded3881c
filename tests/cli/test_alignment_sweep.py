"""``sweeps/alignment.yaml``: every job it launches composes, and each is the command the
instance-alignment comparison was first run with by hand (results/alignment_s100/*.sh), plus
the second evaluation with the alignment stage for the fused models."""

from __future__ import annotations

from pathlib import Path

import pytest
from ca_run_helpers import describe, run_cli
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from contrastalign.config import register_configs
from contrastalign.config.compose import compose_config

SWEEPS = Path(__file__).resolve().parents[2] / "sweeps"
JOBS = str(OmegaConf.load(SWEEPS / "alignment.yaml").hydra.sweeper.params.alignment_job).split(",")
# results/alignment_s100/e0e1.sh and e4.sh, without the tuning seed and the operational keys
# (data.seed=100, trainer.threads=1, trainer.progress=false): COMMON, then each job's part.
BY_HAND_COMMON = [
    "preset=bench",
    "data.num_val=600",
    "eval.noise=[clean,spatial:graphbev_code,temporal:3]",
    "trainer.init_from=LIDAR_PRETRAIN_CHECKPOINT",
]
SAME = [
    "data.augment.misalign_prob=0.5",
    "data.augment.misalign_mode=graphbev_code",
    "data.augment.lag_prob=0.25",
    "data.augment.lag_max_s=0.5",
    "fusion.camera_dropout=0.2",
]
EDGES = ["eval.align_also=[edges]"]
BY_HAND = {
    "lidar_only": ["fusion=lidar_only"],
    "concat_misaligned": ["fusion=concat", *SAME, *EDGES],
    "contrastalign_local_misaligned": ["fusion=contrastalign_local", *SAME, *EDGES],
    "contrastalign": ["fusion=contrastalign", *EDGES],
}


def _sweep_job(job: str):
    register_configs()
    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(SWEEPS), version_base="1.3"):
        return compose(config_name="alignment", overrides=[f"alignment_job={job}"])


def test_the_sweep_launches_the_four_models():
    assert sorted(JOBS) == sorted(BY_HAND)


@pytest.mark.parametrize("job", JOBS)
def test_every_job_is_the_command_run_by_hand(job):
    got = OmegaConf.to_container(_sweep_job(job), resolve=True)
    want = OmegaConf.to_container(compose_config([*BY_HAND_COMMON, *BY_HAND[job]]), resolve=True)
    assert got == want


def test_the_cli_shows_a_job_with_the_recipe():
    r = run_cli(
        "contrastalign-train",
        [
            "-cd",
            str(SWEEPS),
            "-cn",
            "alignment",
            "alignment_job=contrastalign_local_misaligned",
            "--cfg",
            "job",
        ],
        timeout=120,
    )
    assert r.returncode == 0, describe(r)
    job = OmegaConf.create(r.stdout)
    assert job.fusion._target_.endswith("ContrastAlignLocalFusion") and job.fusion.camera_dropout == 0.2
    assert job.data.augment.misalign_prob == 0.5 and list(job.eval.align_also) == ["edges"]
