# @package _global_
# The CPU demo: small images and BEV grid, sized so that `make demo` trains and evaluates in
# under 10 minutes on 2 cores. Option-specific sizes: preset/head/demo_*.yaml, preset/data/demo_*.yaml.
image:
  height: 128
  width: 352
grid:
  xbound: [-51.2, 51.2, 0.8]
  ybound: [-51.2, 51.2, 0.8]
  zbound: [-10.0, 10.0, 20.0]
  dbound: [1.0, 52.0, 1.0]
  point_cloud_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
view_transform:
  out_channels: 32
  bev_pool: fused
lidar:
  pillar_size: null
  max_pillars: 16000
  pfn_channels: 32
  backbone_channels: [32, 64]
  layer_nums: [1, 1]
  layer_strides: [2, 2]
  fpn_channels: [32, 32]
  upsample_strides: [1, 2]
fusion:
  out_channels: 64
trainer:
  max_steps: 300
  batch_size: 2
  num_workers: 1
  checkpoint_every: 100
eval:
  noise: [clean, "spatial:dong2023:3", "temporal:3"]
  max_samples: 32
logger:
  viz_every: 50
