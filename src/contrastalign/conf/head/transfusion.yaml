# TransFusion head (BEVFusion's), with its own BEV decoder (SECOND + SECONDFPN). Defaults are
# the anchors' nuScenes values (ANCHORS.md "TransFusion head"); in_channels comes from the detector.
defaults:
  - transfusion_schema
  - _self_

_target_: contrastalign.models.heads.transfusion.TransFusionHead
xbound: ${grid.xbound}
ybound: ${grid.ybound}
num_classes: 10
decoder:                   # null: run the head on the fused BEV directly
  out_channels: [128, 256]
  layer_nums: [5, 5]
  layer_strides: [1, 2]
  fpn_out_channels: [256, 256]
  upsample_strides: [1, 2]
hidden_channels: 128
num_proposals: 200
num_heads: 8
ffn_channels: 256
dropout: 0.1
peak_kernel: 3
unsuppressed_classes: [pedestrian, traffic_cone]
cls_cost_weight: 0.15
reg_cost_weight: 0.25
iou_cost_weight: 0.25
gaussian_overlap: 0.1
min_radius: 2
code_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]
loss_heatmap_weight: 1.0
loss_cls_weight: 1.0
loss_bbox_weight: 0.25
score_threshold: 0.0
max_boxes: 200
