"""``SyntheticSource``: the SampleSource protocol, the on-disk cache and configuration."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from contrastalign.config.data import SyntheticDataConfig
from contrastalign.config.world import WorldConfig
from contrastalign.data.sample import Sample
from contrastalign.data.source import SampleSource
from contrastalign.data.synthetic import SyntheticSource
from contrastalign.data.synthetic.cache import sample_from_arrays, sample_to_arrays

FIELDS = [f.name for f in dataclasses.fields(Sample)]


def _cfg(**kw):
    base = dict(
        seed=1, num_train=10, num_val=3, image_height=32, image_width=88, cache_dir=None, world=WorldConfig()
    )
    base.update(kw)
    return base


def _assert_same(a: Sample, b: Sample) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
            assert x.dtype == y.dtype, name
        else:
            assert x == y, name


def test_implements_the_sample_source_protocol():
    train, val = SyntheticSource(_cfg(), "train"), SyntheticSource(_cfg(), "val")
    assert isinstance(train, SampleSource) and train.split == "train"
    assert len(train) == 10 and len(val) == 3
    assert isinstance(train[9], Sample) and train[-1].token == train[9].token
    with pytest.raises(IndexError, match="out of range"):
        train[10]
    assert len(list(iter(val))) == 3
    # Keyframes of a scene share the scene and are keyframe_interval_s apart.
    f = WorldConfig().frames_per_scene
    a, b = train[0], train[1]
    assert a.scene == b.scene and b.timestamp - a.timestamp == 500_000
    assert train[f].scene != a.scene
    # Train and val never share a scene.
    assert not {train[i].scene for i in range(10)} & {val[i].scene for i in range(3)}


def test_accepts_composed_configs_and_dataclasses():
    from contrastalign.config.compose import compose_config

    cfg = compose_config(
        ["image.height=32", "image.width=88", "data.num_train=4", "data.world.night_fraction=1.0"]
    )
    src = SyntheticSource(cfg.data, "train")
    assert len(src) == 4 and src[0].images.shape == (6, 32, 88, 3) and src[0].night
    dc = SyntheticDataConfig(image_height=32, image_width=88, num_val=2)
    assert len(SyntheticSource(dc, "val")) == 2


def test_bad_configuration_is_explained():
    with pytest.raises(ValueError, match="split"):
        SyntheticSource(_cfg(), "test")
    with pytest.raises(ValueError, match=r"image_height.*interpolation"):
        SyntheticSource(SyntheticDataConfig(), "train")  # "${image.height}" left unresolved
    with pytest.raises(ValueError, match="lacks 'world'"):
        SyntheticSource({k: v for k, v in _cfg().items() if k != "world"}, "train")
    with pytest.raises(ValueError, match="data.world"):
        SyntheticSource(_cfg(world={"radius_mm": 3}), "train")


def test_composition_rejects_unknown_world_keys():
    from contrastalign.config.compose import ConfigError, compose_config

    with pytest.raises(ConfigError, match="typo"):
        compose_config(["data.world.typo=1"])
    with pytest.raises(ConfigError, match="frequency"):
        compose_config(["data.world.classes.car.frequency=abc"])


def test_serialisation_round_trip():
    s = SyntheticSource(_cfg(), "train")[2]
    _assert_same(s, sample_from_arrays(sample_to_arrays(s)))


def test_cache_returns_identical_samples_without_rendering(tmp_path, monkeypatch):
    cfg = _cfg(cache_dir=str(tmp_path))
    first = SyntheticSource(cfg, "train")
    s1, lag1 = first[4], first.lagged(4, 0.3, "camera")
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 2 and not list(tmp_path.glob("*.tmp"))
    second = SyntheticSource(cfg, "train")

    def no_render(*a, **k):
        raise AssertionError("the cache should have answered")

    monkeypatch.setattr(second.world, "render", no_render)
    _assert_same(s1, second[4])
    _assert_same(lag1, second.lagged(4, 0.3, "camera"))
    _assert_same(s1, SyntheticSource(_cfg(), "train")[4])  # cached == uncached


def test_cache_key_follows_the_config(tmp_path):
    a = SyntheticSource(_cfg(cache_dir=str(tmp_path)), "train")
    a[0]
    b = SyntheticSource(_cfg(cache_dir=str(tmp_path), world=WorldConfig(lidar_dropout=0.2)), "train")
    b[0]
    assert a.fingerprint != b.fingerprint and len(list(tmp_path.glob("*.npz"))) == 2


@pytest.mark.parametrize("damage", ["garbage", "truncate", "missing_field"])
def test_corrupt_cache_file_is_regenerated_with_a_warning(tmp_path, damage):
    cfg = _cfg(cache_dir=str(tmp_path))
    good = SyntheticSource(cfg, "train")[1]
    (path,) = tmp_path.glob("*.npz")
    if damage == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:1000])
    else:
        arrays = sample_to_arrays(good)
        del arrays["boxes"]
        np.savez_compressed(path, **arrays)
    with pytest.warns(RuntimeWarning, match="regenerating"):
        again = SyntheticSource(cfg, "train")[1]
    _assert_same(good, again)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rewritten file reads back cleanly
        _assert_same(good, SyntheticSource(cfg, "train")[1])
