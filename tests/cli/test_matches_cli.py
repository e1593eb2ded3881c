"""``contrastalign-matches`` on a trained tiny ContrastAlign run: one row per setting, the JSON
beside the checkpoint, statistics within their ranges, the counts equal to the val samples; a
model of another fusion and a missing argument are refused clearly."""

from __future__ import annotations

import json
import math

import pytest
from ca_run_helpers import describe, run_cli, trained_run

EVAL = ["eval.max_samples=4", "eval.batch_size=2", "eval.num_workers=0", "trainer.threads=1"]


# Both tests below share one tiny trained ContrastAlign run (~100 s on 2 shared cores): slow.
@pytest.mark.slow
def test_statistics_of_a_trained_contrastalign_run(tmp_path_factory):
    run, _ = trained_run(tmp_path_factory.getbasetemp() / "ca_trained", ("fusion=contrastalign",))
    ckpt = run / "checkpoints" / "last.pt"
    r = run_cli("contrastalign-matches", [f"checkpoint={ckpt}", *EVAL])
    assert r.returncode == 0, describe(r)
    rows = [line for line in r.stdout.splitlines() if line.startswith("| ") and "setting" not in line]
    assert [row.split("|")[1].strip() for row in rows] == [
        "clean",
        "spatial/graphbev_code",
        "temporal/camera_lag_s3",
    ]
    # Each call writes its own evaluation directory, with the record of what ran.
    records = sorted((run / "eval").glob("*/matches.json"))
    assert len(records) == 1, records
    assert {"config.yaml", "overrides.yaml", "checkpoint.json"} <= {
        p.name for p in records[0].parent.iterdir()
    }
    assert f"match statistics: {records[0]}" in r.stdout, describe(r)
    out = json.loads(records[0].read_text())
    assert out["radius_m"] == 2.0
    for name, s in out["settings"].items():
        assert s["samples"] == 4, name
        assert 0 < s["lidar_proposals"] <= 200, name  # fusion.num_proposals
        for key in (
            "lidar_recall",
            "camera_recall",
            "matched",
            "match_is_nearest",
            "candidate_recall",
            "same_object",
            "same_object_matched",
            "same_place",
        ):
            assert math.isnan(s[key]) or 0 <= s[key] <= 1, (name, key)
        # A match is one of the candidates: the ceiling holds.
        if s["targets"]:
            assert s["same_object"] <= s["candidate_recall"], name
        if s["matched"] > 0:
            assert 0.3 <= s["similarity"] <= 1.0, name  # fusion.match_threshold: 0.3


def test_other_fusions_and_missing_arguments_are_refused(tiny_run):
    ckpt = tiny_run[0] / "checkpoints" / "last.pt"  # fusion=concat
    r = run_cli("contrastalign-matches", [f"checkpoint={ckpt}", *EVAL])
    assert r.returncode == 1 and "ConcatFusion" in r.stderr and "fusion=contrastalign" in r.stderr, describe(
        r
    )
    r = run_cli("contrastalign-matches", [])
    assert r.returncode == 2 and "checkpoint=PATH is required" in r.stderr, describe(r)


@pytest.mark.slow
def test_the_retrieval_threshold_is_an_inference_override(tmp_path_factory, tmp_path):
    # fusion.match_threshold changes no weight: contrastalign-eval and contrastalign-matches take
    # it; at 1 (cosine similarity's maximum; a match needs a similarity above the threshold)
    # nothing can match, and beyond [-1, 1] it is refused. Weight-changing keys stay refused.
    run, _ = trained_run(tmp_path_factory.getbasetemp() / "ca_trained", ("fusion=contrastalign",))
    ckpt = run / "checkpoints" / "last.pt"
    out = tmp_path / "m.json"
    r = run_cli(
        "contrastalign-matches",
        [f"checkpoint={ckpt}", *EVAL, "fusion.match_threshold=1.01", "eval.noise=[clean]", f"out={out}"],
    )
    assert r.returncode == 1 and "fusion.match_threshold=1.01" in r.stderr and "[-1, 1]" in r.stderr, (
        describe(r)
    )
    before = set((run / "eval").glob("*/matches.json"))
    r = run_cli(
        "contrastalign-matches",
        [f"checkpoint={ckpt}", *EVAL, "fusion.match_threshold=1.0", "eval.noise=[clean]", f"out={out}"],
    )
    assert r.returncode == 0, describe(r)
    # A new record beside any earlier one (none is overwritten), and the out= copy equal to it.
    (new,) = set((run / "eval").glob("*/matches.json")) - before
    assert new.read_text() == out.read_text()
    assert json.loads(out.read_text())["settings"]["clean"]["matched"] == 0
    r = run_cli(
        "contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "fusion.match_threshold=0.9", f"out={out}"]
    )
    assert r.returncode == 0, describe(r)
    r = run_cli("contrastalign-eval", [f"checkpoint={ckpt}", *EVAL, "fusion.k=3", f"out={out}"])
    assert r.returncode == 1 and "fusion.k" in r.stderr, describe(r)
    # The oracle is an inference override too: every target proposal is matched to its
    # object's counterpart, under misalignment as on clean data.
    r = run_cli(
        "contrastalign-matches",
        [
            f"checkpoint={ckpt}",
            *EVAL,
            "fusion.oracle=match",
            "eval.noise=[clean,spatial:graphbev_code]",
            f"out={out}",
        ],
    )
    assert r.returncode == 0, describe(r)
    for name, s in json.loads(out.read_text())["settings"].items():
        if s["targets"]:
            assert s["same_object"] == 1.0 and s["candidate_recall"] == 1.0, name
