"""Each frame's calibration estimated from its own LiDAR and images, against the truth where it is
known (``contrastalign-calib``; the recording is ``viz/calib.py``).

    run = prepare(["data=synthetic"], noise="spatial:graphbev_code", n=4)
    frames = [calibrate(run.aligner, run.sample(i), run.truth_known) for i in run.indices]
    print(summary_table(summarize(frames)))

The data and the aligner come from the composed config (``align=edges`` and ``preset=bench`` for
the synthetic world unless the overrides name another), the corruption from ``noise``, a
``data/misalign.parse_noise`` spec seeded by ``eval.seed`` as the evaluation seeds it.

**The truth.** The synthetic world is rendered with the calibration it is told, so the truth is
known on clean frames too; a corruption records it (``Sample.true_cam2lidar``, and for a lagged
camera ``Sample.true_cam_lag_s``, which moves each camera by the ego's motion to where it really
was: ``true_calibration``). Real clean frames carry only their recorded calibration, whose own
error nobody knows: there the residuals are measured from the told calibration, so "before" is 0
by definition and "after" is how far the estimate moved the points (``FrameCalib.truth_known``).

**The measures.** A *correction* is ``params.correction_between``'s ``(w, tau)``, reported as its
rotation angle (degrees) and translation length (cm): the told error is the correction from the
told calibration to the truth (what was wrong), the estimate the correction from the told
calibration to the estimated one (what the aligner changed); they agree when the estimate is
right. A *displacement* is ``data/misalign.camera_displacements``' measure: pixels between each
LiDAR point projected with one calibration and with the reference, over the points in view.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from contrastalign.data.ego_motion import camera_lag_correction
from contrastalign.data.misalign import Corrupt, NoiseSetting, camera_displacements, parse_noise
from contrastalign.data.sample import Sample
from contrastalign.models.align import AlignFrame, AlignmentEstimate, AlignmentWarning, build_aligner
from contrastalign.models.align.params import correction_between

__all__ = [
    "CalibRun",
    "CameraCalib",
    "FrameCalib",
    "calib_overrides",
    "prepare",
    "true_calibration",
    "calibrate",
    "summarize",
    "truth_note",
    "frame_table",
    "summary_table",
    "report",
]


def calib_overrides(overrides: Sequence[str]) -> list[str]:
    """``overrides`` with the tool's defaults before them: ``align=edges`` unless an ``align=`` is
    given, and ``preset=bench`` (the benchmark's world) for the synthetic data unless a
    ``preset=`` is given (the bench preset sets ``data.world``, which ``data=nuscenes`` lacks)."""
    groups = {o.split("=", 1)[0].lstrip("+~"): o.split("=", 1)[1] for o in overrides if "=" in o}
    defaults = []
    if "align" not in groups:
        defaults.append("align=edges")
    if groups.get("data", "synthetic") == "synthetic" and "preset" not in groups:
        defaults.append("preset=bench")
    return defaults + list(overrides)


@dataclass
class CalibRun:
    """What ``prepare`` composed: the config, the data source, the corruption, the aligner.

    indices: the source indices to calibrate (frame ``k`` of the run is ``indices[k]``).
    rendered: the data is the synthetic world (rendered with its told calibration).
    """

    cfg: object
    source: object
    setting: NoiseSetting
    noise: str
    align: str
    aligner: object
    indices: list[int]
    rendered: bool
    overrides: list[str] = field(default_factory=list)

    def sample(self, index: int) -> Sample:
        """Source sample ``index`` with the corruption applied (un-augmented, as the source
        gives it). Raises ``TemporalLagUnavailable`` where the data has no earlier frame."""
        return Corrupt(self.setting)(self.source, index)

    def truth_known(self, sample: Sample) -> bool:
        """Whether the true calibration of ``sample`` is known (the module docstring)."""
        return self.rendered or sample.true_cam2lidar is not None or sample.true_cam_lag_s is not None


def prepare(
    overrides: Sequence[str] = (), noise: str | None = None, split: str = "val", first: int = 0, n: int = 4
) -> CalibRun:
    """Compose the config (``calib_overrides``), build the source of ``split``, the corruption
    and the aligner. Samples ``first .. first + n - 1`` are asked for; a synthetic split is
    extended to hold them (its frames do not depend on its length) unless ``data.num_<split>``
    is among the overrides; a real split gives what it has.

    Raises ``ConfigError`` (a bad override, naming it), ``ValueError`` (a bad ``noise`` spec, a
    bad ``n``/``first``/``split``), ``FileNotFoundError`` (no data at ``data.root``)."""
    from contrastalign.config.compose import compose_config
    from contrastalign.data.dataset import build_source

    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    if first < 0:
        raise ValueError(f"first must be >= 0, got {first}")
    overrides = calib_overrides(overrides)
    cfg = compose_config(overrides)
    setting = parse_noise(noise or "clean", seed=int(cfg.eval.seed))
    rendered = str(cfg.data.name) == "synthetic"
    key = f"num_{split}"
    if rendered and key in cfg.data and not any(o.startswith(f"data.{key}=") for o in overrides):
        cfg.data[key] = max(int(cfg.data[key]), first + n)
    source = build_source(cfg.data, split)
    if first >= len(source):
        raise ValueError(f"first={first} is past the end of the {split} split ({len(source)} samples)")
    indices = list(range(first, min(first + n, len(source))))
    aligner = build_aligner(cfg.align)
    align = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0].lstrip("+~") == "align"][-1]
    return CalibRun(cfg, source, setting, noise or "clean", align, aligner, indices, rendered, overrides)


def true_calibration(sample: Sample) -> np.ndarray:
    """(C, 4, 4) where each camera really was: the calibration the images were captured with
    (``Sample.captured_cam2lidar``), moved by its true lag along the ego's motion
    (``data/ego_motion.camera_lag_correction``) where a lag was applied."""
    T = sample.captured_cam2lidar.copy()
    if sample.true_cam_lag_s is not None:
        for c in range(len(T)):
            T[c] = camera_lag_correction(sample, c, float(sample.true_cam_lag_s[c])) @ T[c]
    return T


def _angle_deg(theta: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(theta[:3])))


def _length_cm(theta: np.ndarray) -> float:
    return float(np.linalg.norm(theta[3:6]) * 100.0)


def _median(x: np.ndarray | None) -> float | None:
    return None if x is None or len(x) == 0 else float(np.median(x))


@dataclass
class CameraCalib:
    """One camera of one frame.

    told_error: (6,) the correction told -> truth (rad, m; ``params.py``); None where the truth
        is unknown.
    estimate: (6,) the correction told -> estimate.
    before_px, after_px: median displacement (px) of the camera's points with the told and the
        estimated calibration from the truth (from the told one where the truth is unknown:
        then ``before_px`` is None); None where no point is in view.
    points: how many of the camera's points were measured (in view under both).
    """

    name: str
    told_error: np.ndarray | None
    estimate: np.ndarray
    before_px: float | None
    after_px: float | None
    points: int
    confidence: float
    accepted: bool

    def as_dict(self) -> dict:
        e = self.told_error
        return {
            "camera": self.name,
            "told_rot_deg": None if e is None else _angle_deg(e),
            "told_trans_cm": None if e is None else _length_cm(e),
            "told_correction": None if e is None else e.tolist(),
            "est_rot_deg": _angle_deg(self.estimate),
            "est_trans_cm": _length_cm(self.estimate),
            "est_correction": self.estimate.tolist(),
            "before_px": self.before_px,
            "after_px": self.after_px,
            "points": self.points,
            "confidence": self.confidence,
            "accepted": self.accepted,
        }


@dataclass
class FrameCalib:
    """One frame's estimate and its measures.

    truth: (C, 4, 4) ``true_calibration`` where known, else None.
    before, after: (P,) every measured (point, camera) displacement (px), pooled over the
        cameras; ``before`` is None where the truth is unknown (``after`` is then measured from
        the told calibration).
    true_lag_s: (C,) each camera's true lag (s; zeros where none was applied), None where the
        truth is unknown.
    """

    frame: int
    index: int
    token: str
    truth_known: bool
    truth: np.ndarray | None
    estimate: AlignmentEstimate
    cameras: list[CameraCalib]
    before: np.ndarray | None
    after: np.ndarray
    true_lag_s: np.ndarray | None

    @property
    def warnings(self) -> list[str]:
        """The estimator's warnings for this frame, each once, in order."""
        return list(dict.fromkeys(self.estimate.warnings))

    def as_dict(self) -> dict:
        e = self.estimate
        return {
            "frame": self.frame,
            "index": self.index,
            "token": self.token,
            "truth_known": self.truth_known,
            "structure": e.structure,
            "lag_s": e.lag_s,
            "true_lag_s": None if self.true_lag_s is None else self.true_lag_s.tolist(),
            "before_median_px": _median(self.before),
            "after_median_px": _median(self.after),
            "seconds": e.seconds,
            "base_rate": e.scores.get("base_rate"),
            "warnings": self.warnings,
            "cameras": [c.as_dict() for c in self.cameras],
        }


def calibrate(aligner, sample: Sample, truth_known: bool, frame: int = 0, index: int = 0) -> FrameCalib:
    """Estimate ``sample``'s calibration with ``aligner`` (``.estimate(AlignFrame)``) and measure
    it against the truth (``truth_known``; see the module docstring). The estimator's
    ``AlignmentWarning``s are not raised as Python warnings: they are in ``FrameCalib.warnings``
    (the estimate carries each message), for the caller to show once."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AlignmentWarning)
        est = aligner.estimate(AlignFrame.from_sample(sample))
    told = np.asarray(sample.cam2lidar, dtype=np.float64)
    truth = true_calibration(sample) if truth_known else None
    reference = told if truth is None else truth
    before = None if truth is None else camera_displacements(sample, told, truth)
    after = camera_displacements(sample, est.cam2lidar, reference)
    error = None if truth is None else correction_between(told, truth)
    change = correction_between(told, est.cam2lidar)
    cameras = [
        CameraCalib(
            name=str(name),
            told_error=None if error is None else error[c],
            estimate=change[c],
            before_px=None if before is None else _median(before[c]),
            after_px=_median(after[c]),
            points=int(len(after[c])),
            confidence=float(est.confidence[c]),
            accepted=bool(est.accepted[c]),
        )
        for c, name in enumerate(sample.cam_names)
    ]
    if truth is None:
        true_lag = None
    elif sample.true_cam_lag_s is None:
        true_lag = np.zeros(len(told))
    else:
        true_lag = np.asarray(sample.true_cam_lag_s, dtype=np.float64)
    return FrameCalib(
        frame=int(frame),
        index=int(index),
        token=str(sample.token),
        truth_known=truth is not None,
        truth=truth,
        estimate=est,
        cameras=cameras,
        before=None if before is None else np.concatenate(before),
        after=np.concatenate(after),
        true_lag_s=true_lag,
    )


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if len(x) else None


def summarize(frames: Sequence[FrameCalib]) -> dict:
    """Over all frames: the median and 90th percentile of the pooled (point, camera)
    displacements before and after (px; ``before_*`` None where no frame's truth is known), the
    frames whose median displacement is over 1 px, before and after, and the mean seconds of an
    estimate."""
    known = [f for f in frames if f.before is not None]
    before = np.concatenate([f.before for f in known]) if known else np.zeros(0)
    after = np.concatenate([f.after for f in frames]) if frames else np.zeros(0)

    def over(xs) -> int:
        return int(sum(1 for x in xs if len(x) and np.median(x) > 1.0))

    return {
        "frames": len(frames),
        "truth_known_frames": len(known),
        "before_median_px": _pct(before, 50),
        "before_p90_px": _pct(before, 90),
        "after_median_px": _pct(after, 50),
        "after_p90_px": _pct(after, 90),
        "frames_over_1px_before": over(f.before for f in known) if known else None,
        "frames_over_1px_after": over(f.after for f in frames),
        "seconds_per_frame": float(np.mean([f.estimate.seconds for f in frames])) if frames else None,
    }


def truth_note(run: CalibRun, sample: Sample) -> str:
    """What the residuals are measured against, in words (the table's header)."""
    if not run.truth_known(sample):
        return (
            "truth unknown (real data, no corruption): 'told error' and 'before' are '-' (the told "
            "calibration is the reference, so before = 0); 'after' is how far the estimate moves the "
            "points from the told calibration"
        )
    what = "the calibration the images were rendered with" if run.rendered else "the recorded calibration"
    if sample.true_cam_lag_s is not None:
        what += ", moved along the ego's motion by each camera's true lag"
    return f"truth: {what}; residuals are displacements from it"


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


_COLS = f"  {'camera':18s} {'told error':^16s}  {'estimated':^16s}  {'residual px':^17s}  {'confidence':>10s}  accepted"
_UNITS = f"  {'':18s} {'deg':>7s} {'cm':>8s}  {'deg':>7s} {'cm':>8s}  {'before':>8s} {'after':>8s}"


def frame_table(f: FrameCalib) -> str:
    """The printed block of one frame: a line of the frame's estimate (structure, lag, time),
    then one row per camera, then the estimator's warnings, each once."""
    e = f.estimate
    true_lag = "-"
    if f.true_lag_s is not None:
        lo, hi = float(f.true_lag_s.min()), float(f.true_lag_s.max())
        true_lag = f"{lo:.3f} s" if hi - lo < 5e-4 else f"{lo:.3f}..{hi:.3f} s"
    # 'accepted' is the spatial search's verdict; an accepted lag moves every camera regardless.
    moved = " (moves every camera)" if e.lag_s > 0 else ""
    lines = [
        f"frame {f.frame} (sample {f.index}, {f.token}): structure {e.structure}; "
        f"lag estimated {e.lag_s:.3f} s{moved}, true {true_lag}; {e.seconds:.2f} s",
    ]
    if e.structure in ("entries", "shared_entries"):
        note = "  the told rotation blocks are not rotations: corrections are measured from their nearest rotations"
        if e.structure == "entries":
            # EdgeAligner's structural step for per-camera entries noise is that nearest rotation.
            note += " (the estimator's first step: it shows in the residuals, not in the corrections)"
        lines.append(note)
    lines += [_COLS, _UNITS]
    for c in f.cameras:
        told = c.told_error
        lines.append(
            f"  {c.name:18s} {_num(None if told is None else _angle_deg(told), '7.2f'):>7s} "
            f"{_num(None if told is None else _length_cm(told), '8.1f'):>8s}  "
            f"{_angle_deg(c.estimate):7.2f} {_length_cm(c.estimate):8.1f}  "
            f"{_num(c.before_px, '8.2f'):>8s} {_num(c.after_px, '8.2f'):>8s}  "
            f"{c.confidence:10.2f}  {'yes' if c.accepted else 'no'}"
        )
    lines += [f"  warning: {w}" for w in f.warnings]
    return "\n".join(lines)


def summary_table(s: dict) -> str:
    """The printed summary of ``summarize``."""
    n = s["frames"]
    over_b = s["frames_over_1px_before"]
    rows = [
        f"summary over {n} frame{'s' if n != 1 else ''} (pooled point displacements, px)",
        f"  {'':8s} {'median':>8s} {'p90':>8s}  frames > 1 px",
        f"  {'before':8s} {_num(s['before_median_px'], '8.2f'):>8s} {_num(s['before_p90_px'], '8.2f'):>8s}  "
        + ("-" if over_b is None else f"{over_b}/{s['truth_known_frames']}"),
        f"  {'after':8s} {_num(s['after_median_px'], '8.2f'):>8s} {_num(s['after_p90_px'], '8.2f'):>8s}  "
        f"{s['frames_over_1px_after']}/{n}",
        f"  seconds per frame: {_num(s['seconds_per_frame'], '.2f')}",
    ]
    return "\n".join(rows)


def report(run: CalibRun, frames: Sequence[FrameCalib]) -> dict:
    """Every number of the run as a JSON-ready dict (NaN and inf as None)."""
    out = {
        "data": str(run.cfg.data.name),
        "split": str(run.source.split),
        "noise": run.noise,
        "noise_seed": int(run.setting.seed),
        "align": run.align,
        "overrides": list(run.overrides),
        "frames": [f.as_dict() for f in frames],
        "summary": summarize(frames),
    }
    return _finite(out)


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
