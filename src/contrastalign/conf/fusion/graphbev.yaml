# GraphBEV (Song et al., ECCV 2024): LocalAlign (view_transform=graph_lss, selected here) and
# GlobalAlign (a learned BEV offset warping the camera BEV onto the LiDAR BEV) before the
# ConvFuser. Ablations: fusion.global_align=false (GlobalAlign off), view_transform=depth_lss
# (LocalAlign off). docs/methods.md, "GraphBEV".
defaults:
  - graphbev_schema
  - override /view_transform@_global_.view_transform: graph_lss
  - _self_

_target_: contrastalign.models.fusion.graphbev.GraphBEVFusion
out_channels: 256         # BEVFusion ConvFuser output
global_align: true        # false: ConvFuser on the un-warped camera BEV
offset_channels: 64       # offset net width (not given by the paper)
max_shift_cells: 3.0      # training shift, uniform in [-3, 3] cells per axis (not given by the paper)
align_loss_weight: 1.0    # weight of loss_global_align (L1, offset vs known shift)
