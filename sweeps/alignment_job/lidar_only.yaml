# @package _global_
# The reference without a camera: stage 2 of the LiDAR-only model, trained clean (its
# eval.align_also would change nothing: it has no alignment stage).
defaults:
  - override /fusion: lidar_only
