# ContrastAlign-local: ContrastAlign's parts (L-/C-Instance heads, 5-point RoI features, InfoNCE,
# the splat before the ConvFuser) recomposed so that the loss trains exactly what the retrieval
# does: for each LiDAR instance, candidates at offsets of its own box in the camera BEV (plus a
# null), the positive by identity (where the camera branch put the object), soft attention
# with the InfoNCE softmax. docs/methods.md, "ContrastAlign-local".
defaults:
  - contrastalign_local_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
temperature: ${temperature} # InfoNCE and attention temperature (the top-level knob)
loss_weight: 0.1            # as fusion=contrastalign's (the official code's commented-out weight)
search_radius: 8.0          # R (m): graphbev_code moves 75 % of the bench objects' camera counterparts by <= 7 m (docs/methods.md)
offset_step: 1.6            # grid pitch (m), 2 cells of the bench grid: 81 offsets within 8 m
score_threshold: 0.1        # LiDAR proposals below this are not aligned
null_candidate: true        # a learned null candidate, so that an instance without a counterpart can abstain
label_sigma: 0.8            # soft identity label: Gaussian std (m) over the candidates' distance to the counterpart
gt_anchors: true            # GT boxes join the loss's anchors in training (fusion uses the proposals only)
assign_radius: 2.0          # a proposal lies on the GT object whose centre is nearest within this (m)
detach_attention: true      # the detection loss does not move which candidate is picked
heatmap_features: false     # RoI features also sample the proposal heads' class heatmaps (detached)
num_proposals: 200
peak_kernel: 5
proposal_channels: 64
proposal_stride: 1
embed_dim: 128
embed_hidden: 256
instance_channels: 64
instance_loss_weight: 1.0
splat_sigma_scale: 0.5
splat_radius_cells: 4
viz_score_threshold: 0.1
instance_conv: sparse
oracle: none                # evaluation only: none | candidate | match (docs/methods.md)
camera_dropout: 0.0         # training-time dropout of the dense camera BEV into the fuser
