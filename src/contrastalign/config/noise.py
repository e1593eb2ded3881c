"""Schema of the ``noise/`` group: one evaluation-time misalignment setting (data/misalign.py)."""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore

from contrastalign.config.choices import Modality, NoiseKind, RotationMode, SpatialPreset


@dataclass
class NoiseConfig:
    kind: NoiseKind = NoiseKind.clean
    # Spatial: dong2023 (Dong et al. 2023, severities 1-5) | graphbev_code | continuous.
    preset: SpatialPreset = SpatialPreset.dong2023
    severity: int = 1
    rot_deg: float = 0.0  # continuous: rotation magnitude (degrees)
    trans_m: float = 0.0  # continuous: translation magnitude (metres)
    rotation_mode: RotationMode = RotationMode.entries  # entries (the benchmark's) | rigid (rotation vector)
    # Temporal: which modality lags; lag from severity ([2,4,6,8,10] sweeps at 20 Hz) or lag_s.
    modality: Modality = Modality.camera
    lag_s: float | None = None
    seed: int = 0


def register(cs: ConfigStore) -> None:
    for name in ("clean", "spatial", "temporal"):
        cs.store(group="noise", name=f"{name}_schema", node=NoiseConfig)
