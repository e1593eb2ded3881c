# Lift-Splat-Shoot (BEVFusion LSSTransform). in_channels comes from the backbone at build time.
defaults:
  - lss_schema
  - _self_

image_size: ["${image.height}", "${image.width}"]
feature_stride: ${backbone.stride}
xbound: ${grid.xbound}            # output BEV grid
ybound: ${grid.ybound}
zbound: ${grid.zbound}
dbound: ${grid.dbound}
