"""Config composition: schema-checked keys and types, groups, and packaging of conf/."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from contrastalign.config import register_configs
from contrastalign.config.compose import ConfigError, compose_config

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]


def test_compose_with_hydra_api():
    register_configs()
    with initialize_config_module(config_module="contrastalign.conf", version_base="1.3"):
        cfg = compose(config_name="config", overrides=["tau=0.2", "k=16"])
    assert cfg.tau == 0.2 and cfg.k == 16
    assert cfg.data.name == "synthetic"
    # Interpolations resolve against the top level.
    assert cfg.data.image_height == cfg.image.height


@pytest.mark.parametrize(
    "override,needle",
    [
        ("tau=abc", "tau"),
        ("k=1.5", "k"),
        ("data.typo=1", "typo"),
        ("typo=3", "typo"),
        ("data=nope", "data/nope"),
        ("data.world.radius_m=far", "radius_m"),
    ],
)
def test_bad_overrides_fail_naming_the_key(override, needle):
    with pytest.raises(ConfigError) as e:
        compose_config([override])
    assert needle in str(e.value)


def test_nuscenes_group_composes():
    cfg = compose_config(["data=nuscenes", "data.root=/data/nuscenes", "data.version=v1.0-mini"])
    assert cfg.data.name == "nuscenes" and cfg.data.root == "/data/nuscenes"
    OmegaConf.resolve(cfg)


def test_conf_ships_in_the_wheel(tmp_path):
    """Configs are package data: a built wheel holds them and composes from an unpacked copy."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(REPO),
        ],
        check=True,
        timeout=300,
    )
    wheel = next(tmp_path.glob("contrastalign-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "contrastalign/conf/config.yaml" in names
    assert "contrastalign/conf/data/synthetic.yaml" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = (
        "import contrastalign, sys; from contrastalign.config.compose import compose_config;"
        "assert contrastalign.__file__.startswith(sys.argv[1]), contrastalign.__file__;"
        "print(compose_config(['data=nuscenes','data.root=/x']).data.name)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(site)],
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "nuscenes"


def test_nuscenes_preset_accumulates_bevfusions_nine_sweeps():
    from contrastalign.config.compose import compose_config as compose

    assert compose(["preset=nuscenes", "data=nuscenes", "data.root=/x"]).data.num_sweeps == 9
    assert compose(["data=nuscenes", "data.root=/x"]).data.num_sweeps == 0  # the reader's default
    assert "num_sweeps" not in compose(["preset=nuscenes"]).data  # the synthetic world has none
