"""Evaluation: the nuScenes detection metric and its breakdowns.

Everything imported here needs only NumPy (no torch), so that ``tools/parity`` can check the
metric against nuscenes-devkit in a venv with numpy<2.
"""

from contrastalign.evaluation.breakdown import (
    BreakdownConfig,
    breakdown_metrics,
    breakdown_results,
    size_cut_points,
)
from contrastalign.evaluation.metrics import (
    DetectionConfig,
    DetectionResult,
    MetricInputError,
    SampleGroundTruth,
    SamplePredictions,
    evaluate,
)

__all__ = [
    "BreakdownConfig",
    "DetectionConfig",
    "DetectionResult",
    "MetricInputError",
    "SampleGroundTruth",
    "SamplePredictions",
    "breakdown_metrics",
    "breakdown_results",
    "evaluate",
    "size_cut_points",
]
