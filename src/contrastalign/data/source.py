"""The protocol every data source implements (the synthetic world, the nuScenes reader).

A source is an indexable collection of keyframes of one split. It also answers the temporal
misalignment question: "give me keyframe ``index``, but with one modality from ``lag_s``
seconds earlier". Ground truth and calibration stay those of the keyframe; only the lagged
modality's *content* changes (the camera images, or the point cloud, as captured earlier).
"""

from __future__ import annotations

from typing import Literal, Protocol, runtime_checkable

from contrastalign.data.sample import Sample

__all__ = ["SampleSource", "Modality", "TemporalLagUnavailable"]

Modality = Literal["camera", "lidar"]


class TemporalLagUnavailable(RuntimeError):
    """The data has no earlier frame for the requested lag (e.g. nuScenes without sweeps)."""


@runtime_checkable
class SampleSource(Protocol):
    split: str

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Sample: ...

    def lagged(self, index: int, lag_s: float, modality: Modality) -> Sample:
        """Keyframe ``index`` with ``modality`` replaced by what the sensor captured at
        ``t - lag_s``. Boxes, labels and every calibration field are the keyframe's.
        Raises ``TemporalLagUnavailable`` when the data cannot provide it."""
        ...
