# LSS with a LiDAR-depth branch (BEVFusion DepthLSSTransform).
defaults:
  - depth_lss_schema
  - _self_

image_size: ["${image.height}", "${image.width}"]
feature_stride: ${backbone.stride}
xbound: ${grid.xbound}            # output BEV grid
ybound: ${grid.ybound}
zbound: ${grid.zbound}
dbound: ${grid.dbound}
