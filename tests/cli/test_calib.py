"""``contrastalign-calib``: on a corrupted synthetic frame it prints the tables, writes a recording
with the told and the corrected projections of every camera and a JSON of the numbers, and the
estimate brings the points closer to the truth; bad arguments fail with exit code 2 and say
what was wrong; it runs on the real frames of nuscenes-mini2; where the truth is unknown the
table says so; the estimator's warnings are printed once, not raised."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from rrd_utils import column_values, entity_components, rrd_verify

from contrastalign.classes import CAMERAS
from contrastalign.cli.calib import main
from contrastalign.engine.calib import calibrate, frame_table, prepare

REPO = Path(__file__).resolve().parents[2]


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else shutil.which(name)


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    # cwd: the bench preset caches rendered frames under ./.cache/synthetic.
    return subprocess.run(
        [_bin("contrastalign-calib"), *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


@pytest.fixture(scope="module")
def graphbev_run(tmp_path_factory):
    """(CompletedProcess, rrd path, JSON dict) of one synthetic frame under graphbev_code."""
    tmp = tmp_path_factory.mktemp("calib")
    out, js = tmp / "calib.rrd", tmp / "calib.json"
    r = _run(["data=synthetic", "noise=spatial:graphbev_code", "n=1", f"out={out}", f"json={js}"], tmp)
    assert r.returncode == 0, r.stderr
    return r, out, json.loads(js.read_text())


def test_prints_the_tables(graphbev_run):
    r, _, _ = graphbev_run
    out = r.stdout
    assert "noise=spatial:graphbev_code" in out and "align=edges" in out
    assert "truth: the calibration the images were rendered with" in out
    assert "structure shared_entries" in out and "lag estimated" in out
    assert all(f"  {cam} " in out for cam in CAMERAS)
    assert "told error" in out and "residual px" in out and "confidence" in out
    assert "summary over 1 frame" in out and "seconds per frame" in out
    assert "AlignmentWarning" not in r.stderr


def test_recording_holds_both_projections_of_every_camera(graphbev_run):
    _, path, _ = graphbev_run
    assert rrd_verify(path, _bin("rerun")).returncode == 0
    ents = entity_components(path)
    differ = []
    for cam in CAMERAS:
        pts = {}
        for view in ("told", "corrected"):
            assert {"Image:buffer", "EncodedImage:blob"} & ents[f"/calib/{cam}/{view}"]
            assert "Points2D:positions" in ents[f"/calib/{cam}/{view}/lidar"]
            assert "Pinhole:image_from_camera" in ents[f"/world/{view}/{cam}"]
            (uv,) = column_values(path, f"/calib/{cam}/{view}/lidar", "Points2D:positions", "frame")
            pts[view] = np.asarray(uv, dtype=np.float64)
        told, corrected = pts["told"], pts["corrected"]
        # The told calibration is off by degrees: fewer of its points land in the image.
        assert len(told) > 0 and len(corrected) > 50
        differ.append(told.shape != corrected.shape or not np.allclose(told, corrected, atol=0.5))
    assert any(differ)
    assert "Points3D:positions" in ents["/world/lidar"]
    assert "TextDocument:text" in ents["/calib/report"]


def test_json_holds_the_numbers_and_the_estimate_helps(graphbev_run):
    _, _, js = graphbev_run
    assert js["data"] == "synthetic" and js["noise"] == "spatial:graphbev_code" and js["align"] == "edges"
    (frame,) = js["frames"]
    assert frame["truth_known"] and frame["structure"] == "shared_entries"
    assert [c["camera"] for c in frame["cameras"]] == list(CAMERAS)
    for c in frame["cameras"]:
        assert c["told_rot_deg"] > 0 and c["told_trans_cm"] > 0 and c["points"] > 0
        assert len(c["told_correction"]) == len(c["est_correction"]) == 6
        assert 0 <= c["confidence"] <= 1 and isinstance(c["accepted"], bool)
        assert c["after_px"] < c["before_px"]
    s = js["summary"]
    assert s["frames"] == 1 and s["seconds_per_frame"] > 0
    assert s["after_median_px"] < s["before_median_px"] and s["after_p90_px"] < s["before_p90_px"]
    assert frame["after_median_px"] < 1.0 < frame["before_median_px"]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["align.bogus=1"], "bogus"),
        (["data.typo=1"], "typo"),
        (["noise=bogus"], "cannot parse noise setting 'bogus'"),
        (["noise=spatial:dong2023:9"], "severity must be in 1..5"),
        (["n=abc"], "n must be an integer"),
        (["n=0"], "n must be at least 1"),
        (["data=nuscenes", "data.root=/nonexistent/nuscenes"], "/nonexistent/nuscenes"),
    ],
)
def test_bad_arguments_fail_clearly_with_exit_code_2(tmp_path, capsys, args, needle):
    out = tmp_path / "x.rrd"
    assert main([*args, f"out={out}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("contrastalign-calib: ") and needle in err
    assert "Traceback" not in err
    assert not out.exists()


def test_python_m_form_exits_2(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "contrastalign.cli.calib", "noise=bogus", f"out={tmp_path / 'x.rrd'}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "cannot parse noise setting 'bogus'" in r.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_nuscenes_mini2(tmp_path, nusc_mini2):
    out, js = tmp_path / "nus.rrd", tmp_path / "nus.json"
    r = _run(
        [
            "data=nuscenes",
            f"data.root={nusc_mini2}",
            "noise=spatial:dong2023:3",
            "n=1",
            f"out={out}",
            f"json={js}",
        ],
        tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "truth: the recorded calibration" in r.stdout and "summary over 1 frame" in r.stdout
    assert "structure entries" in r.stdout
    (frame,) = json.loads(js.read_text())["frames"]
    assert frame["truth_known"] and len(frame["cameras"]) == 6
    assert all(c["before_px"] > 0 for c in frame["cameras"])
    assert "Points2D:positions" in entity_components(out)["/calib/CAM_FRONT/corrected/lidar"]


@pytest.fixture(scope="module")
def clean_run():
    return prepare(["data.cache_dir=null"], noise=None, n=1)


def test_unknown_truth_is_reported_as_such(clean_run):
    # A real clean frame's truth is unknown; the synthetic frame stands in for one here.
    f = calibrate(clean_run.aligner, clean_run.sample(0), truth_known=False)
    assert f.before is None and f.truth is None and f.true_lag_s is None
    assert all(c.before_px is None and c.told_error is None for c in f.cameras)
    # The told calibration is the reference: a clean frame's estimate stays on it.
    assert np.median(f.after) < 0.5
    row = frame_table(f).splitlines()[-1]
    assert row.split()[1:3] == ["-", "-"] and "true -" in frame_table(f)


def test_estimator_warnings_are_printed_once_not_raised(clean_run):
    s = clean_run.sample(0)
    s = s.replace(image_valid=np.array([False] + [True] * 5))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        f = calibrate(clean_run.aligner, s, truth_known=True)
    assert not caught
    (msg,) = [w for w in f.warnings if CAMERAS[0] in w]
    table = frame_table(f)
    assert table.count(msg) == 1 and f"warning: {msg}" in table
