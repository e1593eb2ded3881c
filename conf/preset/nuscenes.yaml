# @package _global_
# The paper's sizes (ContrastAlign Implementation Details; BEVFusion nuScenes): 256 x 704 images,
# Swin-T, DepthLSS with dbound [1, 60, 0.5], BEV 180 x 180 at 0.6 m (pooled at 0.3 m, downsample 2),
# LiDAR range [-54, -54, -5, 54, 54, 3]. For GPUs; runs (slowly) on a CPU.
defaults:
  - override /backbone: swin_t

image:
  height: 256
  width: 704
grid:
  xbound: [-54.0, 54.0, 0.6]
  ybound: [-54.0, 54.0, 0.6]
  zbound: [-10.0, 10.0, 20.0]
  dbound: [1.0, 60.0, 0.5]
  point_cloud_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
view_transform:
  out_channels: 80
  downsample: 2
lidar:
  pillar_size: [0.3, 0.3]
  max_pillars: 30000
  pfn_channels: 64
  backbone_channels: [64, 128, 256]
  layer_nums: [3, 5, 5]
  layer_strides: [2, 2, 2]
  fpn_channels: [128, 64, 64]
  upsample_strides: [1, 2, 4]
fusion:
  out_channels: 256
trainer:
  batch_size: 3   # x 8 GPUs = the paper's batch 24
  # 10 epochs of nuScenes train (28,130 samples / 24 per step). The paper also resamples with
  # CBGS, which this library does not implement (docs/methods.md).
  max_steps: 11720
  num_workers: 4
  eval_every: 0
eval:
  noise: [clean, "spatial:graphbev_code", "temporal:3"]
