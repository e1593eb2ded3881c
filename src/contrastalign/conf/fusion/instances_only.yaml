# Table 6's middle row (C.L. without I.F.): L-/C-Instance heads and RoI features added to the BEV
# at their own proposals' footprints, without contrastive alignment or retrieval.
defaults:
  - instances_only_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
num_proposals: 200
peak_kernel: 5
proposal_channels: 64
proposal_stride: 1          # the proposal heads run on the BEV average-pooled by this factor
instance_channels: 64
instance_loss_weight: 1.0
splat_sigma_scale: 0.5
splat_radius_cells: 4
instance_conv: sparse      # sparse: instance channels convolved on their footprints only; dense: the plain fuser(cat) (same result)
