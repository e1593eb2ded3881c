# GraphBEV LocalAlign: DepthLSS whose depth branch also sees the depths of each projected LiDAR
# point's K nearest projected neighbours (dual depth encoding). docs/methods.md, "GraphBEV".
defaults:
  - graph_lss_schema
  - _self_

image_size: ["${image.height}", "${image.width}"]
feature_stride: ${backbone.stride}
xbound: ${grid.xbound}            # output BEV grid
ybound: ${grid.ybound}
zbound: ${grid.zbound}
dbound: ${grid.dbound}
