# Sensor-level alignment without training: each frame's calibration error and camera time offset,
# estimated from its LiDAR edges against its image edges (models/align/edges.py; docs/methods.md,
# "Sensor-level alignment"). Runs at inference; align.run_in_training=true also in training.
defaults:
  - edges_schema
  - _self_
