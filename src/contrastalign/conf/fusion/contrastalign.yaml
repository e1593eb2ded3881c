# ContrastAlign (Song et al.): L-Instance + C-Instance proposal heads, RoI features, InstanceFusion
# (IoU > tau positives, K nearest negatives, InfoNCE, retrieval at inference), then the ConvFuser.
# docs/methods.md lists every choice the paper leaves open and every deviation.
defaults:
  - contrastalign_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
tau: ${tau}                 # Eq. 7 positives: BEV IoU > tau (Table 7's best: 0.1; Algorithm 1 prints 0.2)
k: ${k}                     # Eq. 9 negatives / retrieval candidates (Table 8's best: 8)
temperature: ${temperature} # InfoNCE temperature (Eq. 1's tau; value not given in the paper)
loss_weight: 0.1            # the official code's commented-out weight (the paper gives none)
loss_form: infonce          # infonce (positive + K negatives in the denominator) | eq10 (the paper's Eq. 10 as printed)
match_threshold: 0.3        # retrieval: minimum cosine similarity of the chosen camera instance
num_proposals: 200          # top-N proposals per head (not given in the paper; TransFusion's query count)
peak_kernel: 5              # "stacked max pool" peak selection: two 3x3 pools = one 5x5 (no NMS)
proposal_channels: 64
proposal_stride: 1          # the proposal heads run on the BEV average-pooled by this factor
embed_dim: 128              # the contrastive space (D)
embed_hidden: 256
instance_channels: 64       # channels of the aligned-instance BEV tensor (+1 similarity channel)
instance_loss_weight: 1.0   # L-/C-Instance focal + L1 losses
gt_rois: true               # add GT RoIs in training (the official code trains on GT RoIs); loss only
gt_roi_jitter: [0.3, 0.05, 0.05]  # camera GT RoIs: centre std (m), log-size std, yaw std (rad)
splat_sigma_scale: 0.5      # Gaussian footprint: std = 0.5 * half-length / half-width
splat_radius_cells: 4
viz_score_threshold: 0.1    # proposals below this score are not sent to the recording
instance_conv: sparse      # sparse: instance channels convolved on their footprints only; dense: the plain fuser(cat) (same result)
oracle: none               # evaluation only: none | candidate (the true camera counterpart joins the K candidates) | match (forced to it)
oracle_radius: 2.0         # the oracle: a LiDAR proposal lies on the GT object whose centre is nearest, within this (m)
