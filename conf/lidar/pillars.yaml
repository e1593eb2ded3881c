# LiDAR branch: pillars -> PointPillars PFN -> BEV canvas -> SECOND + FPN onto the output grid.
# Small by default; see docs for the nuScenes preset (0.3 m pillars, strides [2, 2, 2], 256 channels).
defaults:
  - pillars_schema
  - _self_

point_cloud_range: ${grid.point_cloud_range}
xbound: ${grid.xbound}
ybound: ${grid.ybound}
pfn_channels: 32
backbone_channels: [32, 64]
layer_nums: [1, 2]
layer_strides: [2, 2]
fpn_channels: [32, 32]     # out_channels = 64
upsample_strides: [1, 2]
