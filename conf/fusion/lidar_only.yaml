# LiDAR BEV only (the camera branch is not built): the 'camera matters' baseline.
defaults:
  - lidar_only_schema
  - _self_
