# Spatial misalignment of cam2lidar. noise.preset=dong2023|graphbev_code|continuous
# (dong2023: noise.severity=1..5; continuous: noise.rot_deg=..., noise.trans_m=...).
defaults:
  - spatial_schema
  - _self_
kind: spatial
severity: 3
