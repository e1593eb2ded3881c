# GraphBEV (Song et al., ECCV 2024): LocalAlign (view_transform=graph_lss, selected here) and
# GlobalAlign (a learned BEV offset warping the camera BEV onto the LiDAR BEV) before the
# ConvFuser. Ablations: fusion.global_align=false (GlobalAlign off), view_transform=depth_lss
# (LocalAlign off). docs/methods.md, "GraphBEV".
defaults:
  - graphbev_schema
  - override /view_transform@_global_.view_transform: graph_lss
  - _self_

