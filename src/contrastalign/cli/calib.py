"""``contrastalign-calib``: estimate each frame's calibration from its own LiDAR and images (no
checkpoint), print it against the truth, and write a rerun recording of both projections.

    contrastalign-calib data=synthetic noise=spatial:graphbev_code n=4 out=calib.rrd
    contrastalign-calib data=nuscenes data.root=../shared/data/nuscenes-mini2 data.version=v1.0-mini \\
        noise=spatial:dong2023:3 n=2 json=calib.json
    contrastalign-calib noise=temporal:3 align.share=shared          # an align.* override

This tool's arguments: ``n`` (samples, default 4), ``first`` (the first sample, default 0),
``split`` (default val), ``noise`` (a corruption in the ``eval.noise`` grammar, e.g.
``spatial:graphbev_code``, ``spatial:dong2023:3``, ``temporal:3``; default none, seeded by
``eval.seed`` as the evaluation seeds it), ``out`` (the recording, default calib.rrd) and
``json`` (every printed number as JSON). Every other argument is a Hydra override of the main
config: ``data=synthetic`` (default, with ``preset=bench`` unless a ``preset=`` is given) or
``data=nuscenes data.root=... data.version=...``, ``align=edges`` (default) and any
``align.<key>=<value>`` (``EdgeAligner``'s arguments, ``conf/align/edges.yaml``).

Per frame and camera it prints the told error (the correction from the told calibration to the
truth: rotation angle in degrees, translation in cm), the estimated correction (from the told
calibration to the estimate), the median displacement of the camera's LiDAR points from the
truth with the told and with the estimated calibration (px), the confidence and whether a
correction was accepted; then the frame's estimated and true lag, the told calibration's
structure and the estimator's warnings; then a summary over all frames. Where the truth is not
known (real data without a corruption) the told calibration is the reference, as the header
says. The work is ``engine/calib.py``; the recording ``viz/calib.py``. View with
``rerun calib.rrd``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from contrastalign.cli import tool_args
from contrastalign.config.compose import ConfigError

PROG = "contrastalign-calib"
OWN_ARGS = {"n": "4", "first": "0", "split": "val", "noise": None, "out": "calib.rrd", "json": None}


def _fail(msg: str) -> int:
    print(f"{PROG}: {msg}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parsed = tool_args(argv, __doc__, OWN_ARGS, PROG)
    if isinstance(parsed, int):
        return parsed
    own, overrides = parsed
    counts = {}
    for key in ("n", "first"):
        try:
            counts[key] = int(own[key])
        except ValueError:
            return _fail(f"{key} must be an integer, got {own[key]!r}")
    from contrastalign.data.source import TemporalLagUnavailable
    from contrastalign.engine.calib import (
        calibrate,
        frame_table,
        prepare,
        report,
        summarize,
        summary_table,
        truth_note,
    )
    from contrastalign.viz.calib import CalibRecorder

    try:
        run = prepare(overrides, own["noise"], own["split"], counts["first"], counts["n"])
        # The first sample is read before anything is written: a corruption the data cannot
        # give (a lag without earlier frames) fails here, not half-way through a recording.
        first = run.sample(run.indices[0])
    except (ConfigError, ValueError, FileNotFoundError, TemporalLagUnavailable) as e:
        return _fail(str(e))
    try:
        rec = CalibRecorder(own["out"], first.cam_names)
    except OSError as e:
        return _fail(f"cannot write the recording {own['out']}: {e}; choose another out=PATH")
    data = str(run.cfg.data.name)
    print(
        f"{PROG}: data={data} split={own['split']} noise={run.noise} (seed {run.setting.seed}) "
        f"align={run.align}; {len(run.indices)} frame{'s' if len(run.indices) != 1 else ''}"
    )
    print(truth_note(run, first))
    frames = []
    try:
        for k, index in enumerate(run.indices):
            sample = first if k == 0 else run.sample(index)
            f = calibrate(run.aligner, sample, run.truth_known(sample), frame=k, index=index)
            frames.append(f)
            table = frame_table(f)
            print("\n" + table, flush=True)
            rec.log_frame(k, sample, f.estimate.told, f.estimate.cam2lidar, f.truth, table)
    except TemporalLagUnavailable as e:
        return _fail(f"sample {index}: {e}")
    finally:
        rec.close()
    print("\n" + summary_table(summarize(frames)))
    if own["json"]:
        path = Path(own["json"])
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(report(run, frames), indent=1))
        except OSError as e:
            return _fail(f"cannot write {path}: {e}; choose another json=PATH")
    print(
        f"wrote {len(frames)} frame{'s' if len(frames) != 1 else ''} to {own['out']}  (view: rerun {own['out']})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
