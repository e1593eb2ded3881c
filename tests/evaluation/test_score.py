"""Scoring a results file (``contrastalign-score``) on the real keyframes of nuscenes-mini2, and
the test split (no annotations). The devkit itself scores the same kind of file in
``make parity`` (tools/parity/write_results.py)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from nusc_copy import copy_nuscenes

from contrastalign.config.compose import compose_config
from contrastalign.data.nuscenes import NuScenesSource, official_split_scenes
from contrastalign.engine.score import score_results
from contrastalign.evaluation.metrics import MetricInputError, SampleGroundTruth, SamplePredictions, evaluate
from contrastalign.evaluation.nuscenes_results import results_meta, write_results

META = results_meta(use_camera=True, use_lidar=True)


@pytest.fixture(scope="module")
def mini2_source(nusc_mini2):
    return NuScenesSource(nusc_mini2, "v1.0-mini")


def _data(root, version="v1.0-mini"):
    return compose_config(["data=nuscenes", f"data.root={root}", f"data.version={version}"]).data


def test_table_ground_truth_equals_the_samples_mapped_to_global(mini2_source):
    """Two paths: the tables straight (yaw of the annotation quaternion) and the reader's
    LiDAR-frame sample mapped back with lidar2global; mini2's boxes are level in the LiDAR frame."""
    for i in range(len(mini2_source)):
        table = SampleGroundTruth(**mini2_source.ground_truth(i))
        mapped = SampleGroundTruth.from_sample(mini2_source[i], frame="global")
        assert len(table.boxes) == len(mapped.boxes) > 30
        assert np.allclose(table.boxes[:, :6], mapped.boxes[:, :6], atol=1e-9)
        dyaw = np.angle(np.exp(1j * (table.boxes[:, 6] - mapped.boxes[:, 6])))
        assert np.abs(dyaw).max() < 1e-9
        assert np.array_equal(table.labels, mapped.labels) and np.array_equal(table.num_pts, mapped.num_pts)
        assert np.allclose(table.ego_xy, mapped.ego_xy, atol=1e-9)


def _noisy(source, rng, levels):
    out = {}
    for i in range(len(source)):
        gt = SampleGroundTruth(**source.ground_truth(i))
        keep = rng.random(len(gt.boxes)) < 0.8
        boxes = np.nan_to_num(gt.boxes[keep]).copy()
        boxes[:, :2] += rng.normal(0, 0.7, (len(boxes), 2))
        scores = np.ceil(rng.uniform(0, 1, len(boxes)) * levels) / levels
        out[source.sample_tokens[i]] = (gt, SamplePredictions(boxes, scores, gt.labels[keep]))
    return out


def test_score_of_a_file_is_the_metric_in_the_files_order(tmp_path, nusc_mini2, mini2_source):
    rng = np.random.default_rng(0)
    drawn = _noisy(mini2_source, rng, levels=2)
    order = list(reversed(list(drawn)))  # the file lists the samples in reverse token order
    path = write_results(tmp_path / "r.json", {t: drawn[t][1] for t in order}, META)
    got = score_results(path, _data(nusc_mini2), split="val")
    expected = evaluate({t: drawn[t][0] for t in order}, {t: drawn[t][1] for t in order})
    assert got["clean"]["mAP"] == pytest.approx(expected.mean_ap, abs=1e-12) and expected.mean_ap > 0.1
    assert got["clean"]["NDS"] == pytest.approx(expected.nds, abs=1e-12)
    assert got["clean"]["num_samples"] == 2 and got["clean"]["breakdown"]["distance"]
    assert got["run"]["meta"] == META and got["run"]["split"] == "val"
    # The same function through root/version (the README's form).
    again = score_results(path, root=nusc_mini2, version="v1.0-mini")
    assert again["clean"]["mAP"] == got["clean"]["mAP"]


def test_the_file_order_decides_ties(tmp_path, nusc_mini2, mini2_source):
    """Scores tie across the two samples; the file's order decides which is matched first, so
    listing the samples the other way round changes the score in some draw."""
    differs = 0
    for seed in range(6):
        drawn = _noisy(mini2_source, np.random.default_rng(seed), levels=1)
        forward = write_results(tmp_path / f"f{seed}.json", {t: p for t, (_, p) in drawn.items()}, META)
        back = write_results(
            tmp_path / f"b{seed}.json", {t: p for t, (_, p) in reversed(drawn.items())}, META
        )
        a = score_results(forward, _data(nusc_mini2), with_breakdown=False)["clean"]
        b = score_results(back, _data(nusc_mini2), with_breakdown=False)["clean"]
        differs += a["NDS"] != b["NDS"]
    assert differs > 0


def test_a_file_must_cover_the_split(tmp_path, nusc_mini2, mini2_source):
    drawn = _noisy(mini2_source, np.random.default_rng(1), levels=4)
    first = mini2_source.sample_tokens[0]
    path = write_results(
        tmp_path / "r.json", {first: drawn[first][1], "other": SamplePredictions.empty()}, META
    )
    with pytest.raises(MetricInputError, match="must cover exactly the 2 samples of split 'val'") as e:
        score_results(path, _data(nusc_mini2))
    assert "1 of them have no entry" in str(e.value) and "'other'" in str(e.value)


@pytest.fixture()
def test_version(tmp_path, nusc_mini2):
    """mini2 as a v1.0-test download: no annotations, scenes renamed to official test scenes."""
    root = copy_nuscenes(nusc_mini2, tmp_path / "nus", version="v1.0-mini")
    shutil.move(root / "v1.0-mini", root / "v1.0-test")
    tables = root / "v1.0-test"
    for name in ("sample_annotation", "instance"):
        (tables / f"{name}.json").write_text("[]")
    scenes = json.loads((tables / "scene.json").read_text())
    for sc, name in zip(scenes, official_split_scenes()["test"]):
        sc["name"] = name
    (tables / "scene.json").write_text(json.dumps(scenes))
    return root


def test_the_test_split_reads_without_annotations_and_cannot_be_scored(tmp_path, test_version):
    data = _data(test_version, "v1.0-test")
    source = NuScenesSource.from_config(data, "test")
    assert len(source) == 2 and not source.has_annotations
    sample = source[0]
    assert len(sample.boxes) == 0 and sample.images.shape == (6, 900, 1600, 3)
    path = write_results(
        tmp_path / "r.json", {t: SamplePredictions.empty() for t in source.sample_tokens}, META
    )
    with pytest.raises(MetricInputError, match="has no annotations"):
        score_results(path, data, split="test")
    with pytest.raises(ValueError, match="split=test is an official split of v1.0-test"):
        NuScenesSource.from_config(_data(test_version.parent / "nope", "v1.0-mini"), "test")
