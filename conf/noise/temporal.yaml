# Temporal misalignment: one modality from t - lag. noise.severity=1..5 (0.1..0.5 s) or
# noise.lag_s=...; noise.modality=camera|lidar.
defaults:
  - temporal_schema
  - _self_
kind: temporal
severity: 3
