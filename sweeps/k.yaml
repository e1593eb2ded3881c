# The paper's Table 8: K, the number of nearest camera instances, with tau = 0.1.
#   contrastalign-train -cd sweeps -cn k
defaults:
  - config
  - override preset: bench
  - override fusion: contrastalign
  - _self_

tau: 0.1
eval:
  noise: [clean, "spatial:graphbev_code"]

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      k: 5,8,16
