# LiDAR branch: pillars -> PointPillars PFN -> BEV canvas -> SECOND + FPN onto the output grid.
# The constructor's defaults are PointPillars' / BEVFusion's nuScenes sizes; the demo preset shrinks them.
defaults:
  - pillars_schema
  - _self_

point_cloud_range: ${grid.point_cloud_range}
xbound: ${grid.xbound}
ybound: ${grid.ybound}
