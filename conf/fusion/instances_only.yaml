# Table 6's middle row (C.L. without I.F.): L-/C-Instance heads and RoI features added to the BEV
# at their own proposals' footprints, without contrastive alignment or retrieval.
defaults:
  - instances_only_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
