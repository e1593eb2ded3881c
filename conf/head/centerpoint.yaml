# CenterPoint-style dense head (one task group), with its own BEV decoder; peak decoding, no NMS.
defaults:
  - centerpoint_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
decoder: {}               # a BEVDecoder (SECOND + SECONDFPN) with its defaults; null: none
