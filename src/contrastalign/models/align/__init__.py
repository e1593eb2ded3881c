"""Sensor-level alignment: estimate each frame's calibration error and camera time offset from
its own LiDAR and images, and hand the corrected calibration to the rest of the detector.

- ``params.py``: the correction parameterisation (rotation vector + translation; compose, invert).
- ``structure.py``: what a told calibration that is not rigid says about its own error.
- ``features.py``: LiDAR edge points along the rings, sub-pixel image edges.
- ``scorer.py``: the score of candidate calibrations, vectorised.
- ``search.py``: grid local maxima, compass search.
- ``edges.py``: ``EdgeAligner``, the training-free estimator (``align=edges``).
- ``contrastive.py``: ``ContrastiveAligner``, the learned estimator (``align=contrastive``):
  LiDAR point and image features scored at each candidate's projections, trained with InfoNCE.
- ``types.py``: ``AlignFrame`` (what an aligner may read) and ``AlignmentEstimate``.
- ``stage.py``: the detector's first stage (``align=none|edges``).
"""

from contrastalign.models.align.contrastive import ContrastiveAlign, ContrastiveAligner
from contrastalign.models.align.edges import AlignmentWarning, EdgeAligner
from contrastalign.models.align.stage import AlignOutput, AlignStage, EdgeAlign, NoAlign
from contrastalign.models.align.types import AlignFrame, AlignmentEstimate

__all__ = [
    "AlignFrame",
    "AlignmentEstimate",
    "AlignmentWarning",
    "AlignOutput",
    "AlignStage",
    "ContrastiveAlign",
    "ContrastiveAligner",
    "EdgeAlign",
    "EdgeAligner",
    "NoAlign",
    "build_aligner",
]


def build_aligner(node):
    """The stage named by an ``align`` config node (``hydra.utils.instantiate``); None or a
    missing node is ``NoAlign``."""
    if node is None:
        return NoAlign()
    from hydra.utils import instantiate

    return instantiate(node)
