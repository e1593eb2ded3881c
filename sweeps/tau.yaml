# The paper's Table 7: the IoU threshold tau for positive pairs, with K = 8.
#   contrastalign-train -cd sweeps -cn tau
defaults:
  - config
  - override preset: bench
  - override fusion: contrastalign
  - _self_

k: 8
eval:
  noise: [clean, "spatial:graphbev_code"]

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      tau: 0.05,0.1,0.2
