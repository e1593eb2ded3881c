# Sensor-level alignment with a learned score: candidate calibrations scored by the agreement of
# LiDAR point features with the image features where the points project, trained with InfoNCE
# over candidates (models/align/contrastive.py; docs/methods.md, "align=contrastive"). Needs the
# weights file align.weights (tools/train_align.py writes it). Runs at inference.
defaults:
  - contrastive_schema
  - _self_
