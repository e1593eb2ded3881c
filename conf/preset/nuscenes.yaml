# @package _global_
# The paper's sizes (ContrastAlign Implementation Details; BEVFusion nuScenes): 256 x 704 images,
# Swin-T, DepthLSS with dbound [1, 60, 0.5], BEV 180 x 180 at 0.6 m (pooled at 0.3 m, downsample 2),
# LiDAR range [-54, -54, -5, 54, 54, 3]. For GPUs; runs (slowly) on a CPU.
defaults:
  - override /backbone: swin_t

# The paper's sizes are the constructors' defaults (and the grid's, config/schema.py): this preset
# states only what differs from them.
view_transform:
  downsample: 2
lidar:
  pillar_size: [0.3, 0.3]
trainer:
  batch_size: 3   # x 8 GPUs = the paper's batch 24
  # 10 epochs of nuScenes train (28,130 samples / 24 per step). The paper also resamples with
  # CBGS, which this library does not implement (docs/methods.md).
  max_steps: 11720
  num_workers: 4
  eval_every: 0
eval:
  noise: [clean, "spatial:graphbev_code", "temporal:3"]
