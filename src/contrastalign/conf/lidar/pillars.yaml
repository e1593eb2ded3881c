# LiDAR branch: pillars -> PointPillars PFN -> BEV canvas -> SECOND + FPN onto the output grid.
# Small by default; see docs for the nuScenes preset (0.3 m pillars, strides [2, 2, 2], 256 channels).
defaults:
  - pillars_schema
  - _self_

_target_: contrastalign.models.lidar.encoders.PillarEncoder
point_cloud_range: ${grid.point_cloud_range}
xbound: ${grid.xbound}
ybound: ${grid.ybound}
pillar_size: null          # derived: grid cell / (stride / upsample) of the backbone stages
max_points_per_pillar: 32
max_pillars: 30000
point_features: 5          # x, y, z, intensity, ring
pfn_channels: 32
backbone_channels: [32, 64]
layer_nums: [1, 2]
layer_strides: [2, 2]
fpn_channels: [32, 32]     # out_channels = 64
upsample_strides: [1, 2]
