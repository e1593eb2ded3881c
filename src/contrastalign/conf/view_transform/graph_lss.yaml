# GraphBEV LocalAlign: DepthLSS whose depth branch also sees the depths of each projected LiDAR
# point's K nearest projected neighbours (dual depth encoding). docs/methods.md, "GraphBEV".
defaults:
  - graph_lss_schema
  - _self_

_target_: contrastalign.models.camera.graph_depth.GraphDepthLSSTransform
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
k: ${k}                           # K neighbours (top-level knob; GraphBEV's released config: 8)
dtransform_channels: [8, 32, 64]  # each 1x1 branch -> 8 (cat 16), then BEVFusion's -> 32 -> 64
depthnet_channels: null           # null = the image feature channels (BEVFusion)
knn_backend: auto                 # auto | kdtree | brute (same neighbours; speed only)
