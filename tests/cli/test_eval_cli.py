"""``contrastalign-eval`` on a trained checkpoint: a table and metrics.json equal to the training
run's own final evaluation; a ``noise=`` group override evaluates clean plus that setting;
model-changing overrides, truncated checkpoints and a missing argument are refused clearly."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import pytest
from ca_run_helpers import TRAINED_STEPS, assert_informative, describe, run_cli

# The training run's final evaluation (ca_run_helpers.TRAINED_ARGS): eval.* overrides are not
# carried over from the checkpoint, so they are given again.
EVAL = ["eval.max_samples=4", "eval.batch_size=2", "eval.num_workers=0", "trainer.threads=1"]


def _same_numbers(a, b, path="") -> list[str]:
    """Paths where two metrics trees differ (numbers exactly, NaN equal to NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _same_numbers(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: lengths {len(a)} vs {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same_numbers(x, y, f"{path}[{i}]")]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        same = (math.isnan(a) and math.isnan(b)) if (math.isnan(a) or math.isnan(b)) else a == b
        return [] if same else [f"{path}: {a} vs {b}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def test_eval_reproduces_the_training_runs_metrics(tmp_path, tiny_run):
    run = tiny_run[0]
    out = tmp_path / "m.json"
    args = [f"checkpoint={run / 'checkpoints' / 'last.pt'}", *EVAL, "eval.noise=[clean,spatial:dong2023:3]"]
    r = run_cli("contrastalign-eval", [*args, f"out={out}"])
    assert r.returncode == 0, describe(r)
    assert "setting" in r.stdout and "clean" in r.stdout and "spatial/dong2023_s3" in r.stdout
    assert f"metrics: {out}" in r.stdout
    got = json.loads(out.read_text())
    trained = json.loads((run / "metrics.json").read_text())
    assert_informative(trained)
    assert got["run"]["step"] == TRAINED_STEPS
    for key in ("clean", "spatial", "temporal", "RCE"):
        assert _same_numbers(got[key], trained[key], key) == []


def test_noise_group_override_evaluates_clean_plus_that_setting(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    r = run_cli(
        "contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "noise=spatial", "noise.preset=graphbev_code"]
    )
    assert r.returncode == 0, describe(r)
    # The evaluation's own directory under the run's eval/ (next to its checkpoints/).
    default_out = Path(r.stdout.split("metrics: ", 1)[1].split()[0])
    assert default_out.parent.parent == tiny_run[0] / "eval" and default_out.name == "metrics.json"
    m = json.loads(default_out.read_text())
    assert m["clean"]["num_samples"] == 4
    assert len(m["spatial"]) == 1 and m["temporal"] == {}
    (name,) = m["spatial"]
    assert "graphbev" in name and f"spatial/{name}" in r.stdout
    assert m["spatial"][name]["num_samples"] == 4


def test_model_changing_override_is_refused_with_diff(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    out = tmp_path / "m.json"
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "fusion.out_channels=128", f"out={out}"])
    assert r.returncode == 1, describe(r)
    assert "fusion.out_channels (64 -> 128)" in r.stderr and str(ckpt) in r.stderr
    assert r.stderr.count("->") == 1, "only the changed key is listed"
    assert not out.exists()


def test_truncated_checkpoint_is_refused(tmp_path, tiny_run):
    data = (tiny_run[0] / "checkpoints" / "best.pt").read_bytes()
    bad = tmp_path / "best.pt"
    bad.write_bytes(data[: len(data) - 100])
    r = run_cli("contrastalign-eval", [f"checkpoint={bad}", *EVAL], timeout=120)
    assert r.returncode == 1, describe(r)
    assert f"contrastalign-eval: error: checkpoint {bad} is truncated or corrupt" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "eval").exists()  # no evaluation directory for a checkpoint it cannot read


@pytest.mark.parametrize(
    "args, code, text",
    [
        ([], 2, "checkpoint=PATH is required"),
        (["checkpoint=/nonexistent/last.pt"], 1, "checkpoint /nonexistent/last.pt does not exist"),
    ],
)
def test_argument_errors(args, code, text):
    r = run_cli("contrastalign-eval", args, timeout=120)
    assert r.returncode == code and text in r.stderr, describe(r)


def test_config_error_names_the_key(tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", "eval.typo=1"], timeout=120)
    assert r.returncode == 1 and "eval.typo" in r.stderr, describe(r)


def test_checkpoint_config_wins_over_changed_defaults(tmp_path, tiny_run):
    """A checkpoint whose training overrides compose another model today (simulated by dropping
    the size overrides, as if the defaults had changed) is evaluated as it was trained: its
    stored config is the evaluation's config, nothing is recomposed from the overrides."""
    from contrastalign.engine.checkpoint import load_checkpoint, save_checkpoint

    run = tiny_run[0]
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    state["overrides"] = [o for o in state["overrides"] if not o.startswith(("grid.", "image."))]
    ckpt = save_checkpoint(state, tmp_path / "ckpt" / "last.pt")
    out = tmp_path / "m.json"
    args = [f"checkpoint={ckpt}", *EVAL, "eval.noise=[clean,spatial:dong2023:3]", f"out={out}"]
    r = run_cli("contrastalign-eval", args)
    assert r.returncode == 0, describe(r)
    assert "compose a different model" not in r.stderr  # nothing recomposed, no drift to report
    got, trained = json.loads(out.read_text()), json.loads((run / "metrics.json").read_text())
    assert _same_numbers(got["clean"], trained["clean"], "clean") == []


def test_stored_data_and_eval_sections_win_over_a_recomposed_default(tmp_path, tiny_run):
    """A sweep run stores only its command-line overrides (not the sweep's preset): recomposed,
    they give the default data. Simulated by editing the stored config: the checkpoint's data and
    eval sections are used, and the user's own data.*/eval.* overrides still win."""
    from omegaconf import OmegaConf

    from contrastalign.engine.checkpoint import load_checkpoint, save_checkpoint
    from contrastalign.engine.run import checkpoint_config

    state = load_checkpoint(tiny_run[0] / "checkpoints" / "last.pt")
    stored = OmegaConf.create(state["config"])
    stored.data.world.lidar_beams = 16
    stored.eval.noise = ["clean", "spatial:graphbev_code"]
    state["config"] = OmegaConf.to_yaml(stored)
    ckpt = save_checkpoint(state, tmp_path / "ckpt" / "last.pt")
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, f"out={tmp_path / 'm.json'}"])
    assert r.returncode == 0, describe(r)
    record = OmegaConf.load(Path(r.stdout.split("evaluation record: ", 1)[1].split()[0]) / "config.yaml")
    assert record.data.world.lidar_beams == 16  # the stored data section
    got = json.loads((tmp_path / "m.json").read_text())
    assert set(got["spatial"]) == {"graphbev_code"}  # the stored eval.noise
    cfg = checkpoint_config(state, str(ckpt), ["data.world.lidar_beams=8", "eval.noise=[clean]"])
    assert cfg.data.world.lidar_beams == 8 and list(cfg.eval.noise) == ["clean"]
    assert cfg.data.num_val == stored.data.num_val  # the rest of the stored data section
    cfg = checkpoint_config(state, str(ckpt), [])
    assert cfg.data.world.lidar_beams == 16


def test_only_data_eval_and_inference_overrides_are_accepted(tiny_run):
    """The allow-list: data/eval/noise keys and options, the inference-only fusion keys,
    trainer.threads and device merge onto the stored config; anything else is refused, naming
    the key and what may be overridden; a key the stored config lacks is named too."""
    from omegaconf import OmegaConf

    from contrastalign.config.compose import ConfigError
    from contrastalign.engine.checkpoint import CheckpointError, load_checkpoint
    from contrastalign.engine.run import checkpoint_config

    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    state = load_checkpoint(ckpt)
    stored = OmegaConf.create(state["config"])
    cfg = checkpoint_config(
        state,
        str(ckpt),
        ["noise=spatial", "noise.preset=graphbev_code", "trainer.threads=1", "device=cpu"],
    )
    assert cfg.noise.preset == "graphbev_code" and cfg.trainer.threads == 1 and cfg.device == "cpu"
    assert cfg.fusion == stored.fusion and cfg.image == stored.image and cfg.data == stored.data
    for bad in ("seed=3", "trainer.lr=0.5", "image.height=32", "fusion=concat"):
        with pytest.raises(
            CheckpointError, match=r"(?s)change the model.*may override only data\.\*.*device"
        ):
            checkpoint_config(state, str(ckpt), [bad])
    with pytest.raises(CheckpointError, match=r"trainer\.lr \(.* -> 0\.5\)"):
        checkpoint_config(state, str(ckpt), ["eval.batch_size=1", "trainer.lr=0.5"])
    with pytest.raises(ConfigError, match=r"eval\.typo is not a key"):
        checkpoint_config(state, str(ckpt), ["eval.typo=1"])
    # The stored YAML is untyped: an override is still checked against its section's schema.
    with pytest.raises(ConfigError, match=r"eval\.batch_size=abc"):
        checkpoint_config(state, str(ckpt), ["eval.batch_size=abc"])
    with pytest.raises(ConfigError, match=r"eval\.batch_size=0: must be >= 1"):
        checkpoint_config(state, str(ckpt), ["eval.batch_size=0"])


@pytest.mark.parametrize("threads", [1, 3])
def test_trainer_threads_sets_the_evaluations_torch_threads(tmp_path, tiny_run, threads):
    """trainer.threads was ignored by contrastalign-eval, so two evaluations side by side on 2
    cores ran 2 threads each; two values show the override, not torch's default, decides."""
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    out = tmp_path / "m.json"
    args = [
        f"checkpoint={ckpt}",
        *EVAL[:-1],
        f"trainer.threads={threads}",
        "eval.noise=[clean]",
        f"out={out}",
    ]
    r = run_cli("contrastalign-eval", args)
    assert r.returncode == 0, describe(r)
    assert json.loads(out.read_text())["run"]["threads"] == threads


# --------------------------------------------------------------------------- the record of a run
def _record_dir(r) -> Path:
    return Path(r.stdout.split("evaluation record: ", 1)[1].split()[0])


def test_each_evaluation_keeps_its_own_record(tmp_path, tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    first = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "eval.noise=[clean]"])
    second = run_cli(
        "contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "eval.noise=[clean,spatial:dong2023:1]"]
    )
    assert first.returncode == 0 and second.returncode == 0, describe(first) + describe(second)
    a, b = _record_dir(first), _record_dir(second)
    assert a != b and a.parent == b.parent == tiny_run[0] / "eval"
    ma, mb = json.loads((a / "metrics.json").read_text()), json.loads((b / "metrics.json").read_text())
    assert ma["spatial"] == {} and "dong2023_s1" in mb["spatial"]  # the first was not overwritten
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(b / "config.yaml")
    assert list(cfg.eval.noise) == ["clean", "spatial:dong2023:1"] and cfg.image.height == 64
    rec = OmegaConf.load(b / "overrides.yaml")
    assert (
        "eval.noise=[clean,spatial:dong2023:1]" in rec.overrides
        and "image.height=64" in rec.checkpoint_overrides
    )
    info = json.loads((b / "checkpoint.json").read_text())
    assert info["path"] == str(ckpt.resolve()) and info["step"] == mb["run"]["step"]
    assert info["sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    log = (b / "eval.log").read_text()
    assert "setting" in log and "dong2023_s1" in log  # what it printed
    # An explicit run_dir that already holds an evaluation is refused.
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, f"run_dir={b}"], timeout=120)
    assert r.returncode == 1 and "already holds an evaluation" in r.stderr, describe(r)


def test_results_json_scores_as_the_evaluation(tmp_path, tiny_run):
    """contrastalign-eval results_json=... then contrastalign-score on that file: the same numbers
    as the evaluation's metrics.json (the file keeps the evaluation's sample order)."""
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    res = tmp_path / "results.json"
    args = [f"checkpoint={ckpt}", *EVAL, "eval.noise=[clean,spatial:dong2023:3]", f"results_json={res}"]
    r = run_cli("contrastalign-eval", args)
    assert r.returncode == 0, describe(r)
    evaluated = json.loads((_record_dir(r) / "metrics.json").read_text())
    noisy = tmp_path / "results.spatial_dong2023_s3.json"
    assert res.exists() and noisy.exists()
    doc = json.loads(res.read_text())
    assert len(doc["results"]) == 4 and set(doc["meta"]) == {
        "use_camera",
        "use_lidar",
        "use_radar",
        "use_map",
        "use_external",
    }
    for path, entry in ((res, evaluated["clean"]), (noisy, evaluated["spatial"]["dong2023_s3"])):
        s = run_cli(
            "contrastalign-score",
            [
                f"results_json={path}",
                "data=synthetic",
                "data.num_val=4",
                "image.height=64",
                "image.width=176",
            ],
        )
        assert s.returncode == 0, describe(s)
        assert "mAP" in s.stdout and "car" in s.stdout and "AAE" in s.stdout
        scored = json.loads(path.with_name(f"{path.stem}.metrics.json").read_text())["clean"]
        assert_informative({"clean": entry})
        for key in ("mAP", "NDS"):
            assert scored[key] == pytest.approx(entry[key], abs=1e-12)
        for c, v in entry["per_class"].items():
            assert scored["per_class"][c]["AP"] == pytest.approx(v["AP"], abs=1e-12)


def test_predictions_only_on_the_test_split(tmp_path, tiny_run, nusc_mini2):
    """split=test on v1.0-test (mini2 with its annotations removed): a results file, no metrics."""
    import shutil

    from nusc_copy import copy_nuscenes

    from contrastalign.data.nuscenes import official_split_scenes

    root = copy_nuscenes(nusc_mini2, tmp_path / "nus")
    shutil.move(root / "v1.0-mini", root / "v1.0-test")
    for name in ("sample_annotation", "instance"):
        (root / "v1.0-test" / f"{name}.json").write_text("[]")
    scenes = json.loads((root / "v1.0-test" / "scene.json").read_text())
    for sc, name in zip(scenes, official_split_scenes()["test"]):
        sc["name"] = name
    (root / "v1.0-test" / "scene.json").write_text(json.dumps(scenes))
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"
    data = [
        "data=nuscenes",
        f"data.root={root}",
        "data.version=v1.0-test",
        "split=test",
        "eval.noise=[clean]",
    ]
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, *data], timeout=200)
    assert r.returncode == 1 and "pass results_json=PATH" in r.stderr, describe(r)
    res = tmp_path / "submission.json"
    r = run_cli(
        "contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, *data, f"results_json={res}"], timeout=300
    )
    assert r.returncode == 0, describe(r)
    doc = json.loads(res.read_text())
    assert len(doc["results"]) == 2  # eval.max_samples=4 > the 2 samples
    assert not (_record_dir(r) / "metrics.json").exists() and (_record_dir(r) / "config.yaml").exists()
