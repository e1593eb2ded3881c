# The paper's Table 8: K, the number of nearest camera instances, with tau = 0.1.
# Stage 2 of BEVFusion's recipe: every model of the sweep starts from the stage-1 LiDAR-only
# checkpoint of sweeps/lidar_pretrain.yaml:
#   make sweep NAME=k   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn k trainer.init_from=PRETRAIN/0/checkpoints/last.pt
defaults:
  - config
  - override preset: bench
  - override fusion: contrastalign
  - _self_

tau: 0.1
eval:
  noise: [clean, "spatial:graphbev_code"]

trainer:
  init_from: LIDAR_PRETRAIN_CHECKPOINT  # a placeholder: the run stops and asks for the path

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      k: 5,8,16
