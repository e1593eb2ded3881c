# ContrastAlign (Song et al.): L-Instance + C-Instance proposal heads, RoI features, InstanceFusion
# (IoU > tau positives, K nearest negatives, InfoNCE, retrieval at inference), then the ConvFuser.
# docs/methods.md lists every choice the paper leaves open and every deviation.
defaults:
  - contrastalign_schema
  - _self_

xbound: ${grid.xbound}
ybound: ${grid.ybound}
tau: ${tau}                 # the top-level knobs (their defaults: ContrastAlignFusion)
k: ${k}
temperature: ${temperature}
