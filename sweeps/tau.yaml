# The paper's Table 7: the IoU threshold tau for positive pairs, with K = 8.
# Stage 2 of BEVFusion's recipe: every model of the sweep starts from the stage-1 LiDAR-only
# checkpoint of sweeps/lidar_pretrain.yaml:
#   make sweep NAME=tau   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn tau trainer.init_from=PRETRAIN/0/checkpoints/last.pt
defaults:
  - config
  - override preset: bench
  - override fusion: contrastalign
  - _self_

k: 8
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
      tau: 0.05,0.1,0.2
