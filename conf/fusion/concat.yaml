# BEVFusion's ConvFuser on cat(camera BEV, LiDAR BEV).
defaults:
  - concat_schema
  - _self_
