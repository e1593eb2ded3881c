# CenterPoint-style dense head (one task group), with its own BEV decoder; peak decoding, no NMS.
defaults:
  - centerpoint_schema
  - _self_

_target_: contrastalign.models.heads.centerpoint.CenterPointHead
xbound: ${grid.xbound}
ybound: ${grid.ybound}
num_classes: 10
decoder:                   # null: run the head on the fused BEV directly
  out_channels: [128, 256]
  layer_nums: [5, 5]
  layer_strides: [1, 2]
  fpn_out_channels: [256, 256]
  upsample_strides: [1, 2]
shared_channels: 64
head_channels: 64
peak_kernel: 3
num_peaks: 500
score_threshold: 0.1
max_boxes: 500
gaussian_overlap: 0.1
min_radius: 2
code_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]
loss_heatmap_weight: 1.0
loss_bbox_weight: 0.25
