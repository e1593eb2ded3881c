# The paper's Table 6 (roles of the modules): BEVFusion, + C-/L-Instance, + InstanceFusion.
#   contrastalign-train -cd sweeps -cn modules
defaults:
  - config
  - override preset: bench
  - _self_

eval:
  noise: [clean, "spatial:graphbev_code"]

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      fusion: concat,instances_only,contrastalign
