"""The Python API: a trained detector from its checkpoint, predictions, the nuScenes results format,
and a sample's calibration estimated from its own LiDAR and images.

    from contrastalign import estimate_alignment, load_detector
    det = load_detector("outputs/.../checkpoints/last.pt")   # model + its config, eval mode, on a device
    out = det.predict(samples)          # list[Sample] or a Batch -> one Prediction per sample
    out[0].boxes                        # (K, 9) (x, y, z, l, w, h, yaw, vx, vy), the sample's LiDAR frame
    out[0].to_global(samples[0])        # the same detections in the nuScenes global frame
    out[0].to_nuscenes(samples[0])      # its entries of a nuScenes results file
    est = estimate_alignment(samples[0])  # no checkpoint: the calibration from the sample's own data
    est.cam2lidar                       # (C, 4, 4) camera -> LiDAR, estimated (AlignmentEstimate)

``contrastalign-eval`` builds its model with the same two steps (``detector_config``, then
``Detector.from_state``) and runs the evaluation with ``Detector`` as the predictor, so a script
and the CLI see the same model, config and transform.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from contrastalign.data.collate import Batch, collate
from contrastalign.data.sample import Sample
from contrastalign.evaluation.metrics import SamplePredictions
from contrastalign.evaluation.nuscenes_results import results_meta, sample_results
from contrastalign.models.align.types import AlignmentEstimate

__all__ = ["Prediction", "Detector", "detector_config", "load_detector", "estimate_alignment"]


@dataclass(frozen=True)
class Prediction:
    """The detections of one sample (NumPy).

    Attributes:
        token: the sample token.
        boxes: (K, 9) ``(x, y, z, l, w, h, yaw, vx, vy)``: gravity centre, l along the heading,
            yaw about +z, velocity in m/s; in ``frame``.
        scores: (K,) confidences. labels: (K,) ids into ``classes.CLASSES``.
        frame: ``"lidar"`` (the sample's LiDAR frame, as the model predicts) or ``"global"``.
    """

    token: str
    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    frame: str = "lidar"

    def _check(self, sample: Sample) -> None:
        if sample.token != self.token:
            raise ValueError(
                f"this prediction is of sample {self.token!r}, not of {sample.token!r}: pass the sample it "
                "was predicted for (predict returns one Prediction per sample, in order)"
            )

    def as_metric_input(self) -> SamplePredictions:
        """The ``SamplePredictions`` of the metric (attributes left to its default rule)."""
        return SamplePredictions(boxes=self.boxes, scores=self.scores, labels=self.labels)

    def to_global(self, sample: Sample) -> Prediction:
        """The same detections in the nuScenes global frame (``sample.lidar2global``): centres
        moved, heading and velocity rotated as ``(a, b, 0)`` (mmdet3d's conversion, and what the
        evaluation scores)."""
        self._check(sample)
        if self.frame == "global":
            return self
        moved = self.as_metric_input().transformed(sample.lidar2global)
        return Prediction(self.token, moved.boxes, self.scores, self.labels, frame="global")

    def to_nuscenes(self, sample: Sample) -> list[dict]:
        """This sample's entries of a nuScenes results file (global frame, at most 500, with
        mmdet3d's attribute rule); ``evaluation.nuscenes_results.write_results`` writes a file."""
        return sample_results(self.token, self.to_global(sample).as_metric_input())


def detector_config(checkpoint: str | os.PathLike, overrides: Sequence[str] = ()):
    """``(state, cfg)``: the checkpoint read with ``weights_only=True`` and the config to run it
    with, as ``contrastalign-eval`` takes it (``engine.run.checkpoint_config``: the checkpoint's
    stored config plus ``overrides`` of data, evaluation and inference-only keys; any other
    override is refused)."""
    from contrastalign.engine.checkpoint import load_checkpoint
    from contrastalign.engine.run import checkpoint_config

    state = load_checkpoint(checkpoint)
    return state, checkpoint_config(state, str(checkpoint), list(overrides))


class Detector:
    """A trained ``FusionDetector`` in eval mode on ``device``, with the config it runs under.

    Calling it on a ``Batch`` (``det(batch) -> (detections, aux)``) is the predictor the
    evaluation uses (``engine.evaluate.run_robustness``); ``predict`` is the friendly form.

    Attributes: ``model``, ``cfg`` (the composed config), ``device``, ``checkpoint`` (path),
    ``step`` (the training step it was saved at).
    """

    def __init__(
        self, model: torch.nn.Module, cfg, device: torch.device, checkpoint: str = "", step: int = -1
    ):
        self.model = model.to(device).eval()
        self.cfg = cfg
        self.device = device
        self.checkpoint = str(checkpoint)
        self.step = int(step)
        from contrastalign.data.dataset import build_transform

        self.transform = build_transform(cfg, train=False)

    @classmethod
    def from_state(cls, state: dict, cfg, device: torch.device, checkpoint: str = "") -> Detector:
        """Build the model ``cfg`` describes and load ``state["model"]`` into it, strictly."""
        from contrastalign.engine.checkpoint import load_model_state
        from contrastalign.models.detector import build_detector

        torch.manual_seed(int(cfg.seed))
        model = build_detector(cfg)
        load_model_state(model, state["model"], str(checkpoint))
        return cls(model, cfg, device, checkpoint, int(state.get("step", -1)))

    @torch.no_grad()
    def __call__(self, batch: Batch):
        return self.model(batch.to(self.device))

    @property
    def results_meta(self) -> dict[str, bool]:
        """The ``meta`` block of a results file for this detector (``use_external``: the image
        backbone started from pretrained weights)."""
        fusion = self.model.fusion
        pretrained = bool(fusion.needs_camera and self.cfg.backbone.get("pretrained"))
        return results_meta(
            use_camera=fusion.needs_camera, use_lidar=fusion.needs_lidar, use_external=pretrained
        )

    def source(self, split: str = "val"):
        """The data source of this detector's config (``cfg.data``), e.g. to take samples from."""
        from contrastalign.data.dataset import build_source

        return build_source(self.cfg.data, split)

    def predict(self, samples: Sequence[Sample] | Batch) -> list[Prediction]:
        """One ``Prediction`` per sample, LiDAR frame, in order.

        Args:
            samples: ``Sample`` objects as a data source returns them (un-augmented, any image
                size: each is resized and cropped to the model input as the evaluation does), in
                chunks of ``eval.batch_size``; or a ``Batch`` already collated from such
                transformed samples (e.g. from the evaluation's dataset).
        """
        if isinstance(samples, Batch):
            return self._predict_batch(samples)
        samples = list(samples)
        if not all(isinstance(s, Sample) for s in samples):
            raise TypeError("predict takes a list of Sample objects or a Batch")
        size = max(1, int(self.cfg.eval.batch_size))
        out: list[Prediction] = []
        for start in range(0, len(samples), size):
            chunk = [self.transform(s, None) for s in samples[start : start + size]]
            out += self._predict_batch(collate(chunk))
        return out

    def _predict_batch(self, batch: Batch) -> list[Prediction]:
        detections, _ = self(batch)
        out = []
        for meta, det in zip(batch.meta, detections):
            d = det.numpy()
            out.append(Prediction(str(meta["token"]), d["boxes"], d["scores"], d["labels"]))
        return out


def load_detector(
    checkpoint: str | os.PathLike, device: str | torch.device | None = None, overrides: Sequence[str] = ()
) -> Detector:
    """A trained detector, ready to predict: the model of ``checkpoint`` with the config it was
    trained with (plus ``overrides``, as ``contrastalign-eval`` takes them), in eval mode, on
    ``device`` (default: the config's ``device``, ``auto`` = a GPU when there is one)."""
    from contrastalign.engine.distributed import resolve_device

    state, cfg = detector_config(Path(checkpoint), overrides)
    dev = device if isinstance(device, torch.device) else resolve_device(str(device or cfg.device))
    return Detector.from_state(state, cfg, dev, str(checkpoint))


def _override_value(value) -> str:
    """A Python value as the right-hand side of a Hydra override (``True`` -> ``true``,
    ``None`` -> ``null``, a sequence -> ``[a,b]``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, list | tuple):
        return "[" + ",".join(_override_value(v) for v in value) + "]"
    return str(value)


def estimate_alignment(sample: Sample, align: str = "edges", **overrides) -> AlignmentEstimate:
    """One sample's calibration (and camera time offset) estimated from its own LiDAR and images,
    as the detector's alignment stage would: an ``AlignmentEstimate`` (``cam2lidar`` (C, 4, 4),
    camera -> the un-augmented LiDAR frame; ``lag_s``; per camera ``confidence``, ``accepted``).

    Args:
        sample: a ``Sample`` as a source gives it (any image size and augmentation: the aligner
            reads it through ``AlignFrame.from_sample``, the told calibration only, never
            ``true_cam2lidar``).
        align: the ``align=`` config group option (``edges``: ``EdgeAligner``, no training;
            ``none``: the told calibration).
        **overrides: ``align.<key>=<value>`` (``EdgeAligner``'s arguments, e.g. ``share="shared"``,
            ``max_lag_s=0.3``, ``blur=(1.5, 0.7)``); an unknown key raises ``ConfigError`` naming it.

    The aligner's ``AlignmentWarning``s (a missing or black image, too few points) are raised as
    Python warnings. Each call composes the config; for many samples build the aligner once,
    ``models.align.build_aligner(compose_config(["align=edges"]).align)``, and call its
    ``estimate(AlignFrame.from_sample(s))``.
    """
    from contrastalign.config.compose import compose_config
    from contrastalign.models.align import AlignFrame, build_aligner

    cfg = compose_config(
        [f"align={align}", *(f"align.{k}={_override_value(v)}" for k, v in overrides.items())]
    )
    return build_aligner(cfg.align).estimate(AlignFrame.from_sample(sample))
