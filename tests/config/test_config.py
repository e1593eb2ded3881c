"""Config composition: schema-checked keys and types, groups, and packaging of conf/."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from contrastalign.config import register_configs
from contrastalign.config.compose import ConfigError, compose_config

REPO = Path(__file__).resolve().parents[2]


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
    """The top-level conf/ is package data: a built wheel holds it as contrastalign/conf, and the
    wheel installed into a fresh venv composes from its own copy (not this checkout's)."""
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
    # A fresh venv gets the wheel alone; the dependencies come from this environment's
    # site-packages through a plain path entry, which (unlike a site directory) does not run the
    # editable install's finder, so nothing can fall back on this checkout.
    fresh = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(fresh)], check=True, timeout=120)
    fresh_py = fresh / "bin" / "python"
    site_dirs = subprocess.run(
        [str(fresh_py), "-c", "import site; print(site.getsitepackages()[0])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    deps = next(p for p in map(Path, sys.path) if p.name == "site-packages" and (p / "hydra").is_dir())
    (Path(site_dirs) / "deps.pth").write_text(f"{deps}\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(fresh_py), "install", "-q", "--no-deps", str(wheel)],
        check=True,
        timeout=300,
    )
    code = (
        "import contrastalign, contrastalign.conf, sys; from contrastalign.config.compose import compose_config;"
        "assert contrastalign.conf.__file__.startswith(sys.argv[1]), contrastalign.conf.__file__;"
        "print(compose_config(['data=nuscenes','data.root=/x']).data.name)"
    )
    out = subprocess.run(
        [str(fresh_py), "-c", code, site_dirs],
        env={"PATH": "/usr/bin:/bin"},
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "nuscenes"


def test_the_editable_install_reads_the_top_level_conf():
    """Installed from this checkout (pip install -e, as make install does), the package
    contrastalign.conf is the repository's top-level conf/ itself: an edit there is what runs."""
    import contrastalign.conf

    import contrastalign

    if not Path(contrastalign.__file__).resolve().is_relative_to(REPO / "src"):
        pytest.skip("contrastalign is not installed from this checkout (a wheel?)")
    assert Path(contrastalign.conf.__file__).resolve().parent == REPO / "conf"
    assert not (REPO / "src" / "contrastalign" / "conf").exists()  # one copy of the configs


def test_the_package_list_names_every_package_under_src():
    """pyproject.toml lists the packages by hand (find cannot map conf/ from outside src/)."""
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(REPO / "src").parts)
        for p in (REPO / "src").rglob("__init__.py")
        if "egg-info" not in str(p)
    }
    assert listed == found | {"contrastalign.conf"}


def test_nuscenes_preset_accumulates_bevfusions_nine_sweeps():
    from contrastalign.config.compose import compose_config as compose

    assert compose(["preset=nuscenes", "data=nuscenes", "data.root=/x"]).data.num_sweeps == 9
    assert compose(["data=nuscenes", "data.root=/x"]).data.num_sweeps == 0  # the reader's default
    assert "num_sweeps" not in compose(["preset=nuscenes"]).data  # the synthetic world has none
