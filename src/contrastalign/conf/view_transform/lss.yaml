# Lift-Splat-Shoot (BEVFusion LSSTransform). in_channels comes from the backbone at build time.
defaults:
  - lss_schema
  - _self_

_target_: contrastalign.models.camera.lss.LSSTransform
out_channels: 80                  # BEVFusion camera BEV channels
image_size: ["${image.height}", "${image.width}"]
feature_stride: ${backbone.stride}
xbound: ${grid.xbound}            # output BEV grid
ybound: ${grid.ybound}
zbound: ${grid.zbound}
dbound: ${grid.dbound}            # BEVFusion [1, 60, 0.5] -> D = 118
downsample: 1                     # BEVFusion nuScenes: 2 (pool at 0.3 m, strided conv to 0.6 m)
bev_pool: fast                    # fast | fused | sort_interval | naive
depth_loss_weight: 0.0            # BEVDepth-style LiDAR depth supervision; 0 = off
