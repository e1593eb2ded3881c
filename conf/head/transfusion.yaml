# TransFusion head (BEVFusion's), with its own BEV decoder (SECOND + SECONDFPN). Defaults are
# the anchors' nuScenes values (ANCHORS.md "TransFusion head"); in_channels comes from the detector.
defaults:
  - transfusion_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
decoder: {}               # a BEVDecoder (SECOND + SECONDFPN) with its defaults; null: none
