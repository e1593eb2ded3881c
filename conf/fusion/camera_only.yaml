# Camera BEV only (the LiDAR branch is not built).
defaults:
  - camera_only_schema
  - _self_
