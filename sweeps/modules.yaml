# The paper's Table 6 (roles of the modules): BEVFusion, + C-/L-Instance, + InstanceFusion.
# Stage 2 of BEVFusion's recipe: every model of the sweep starts from the stage-1 LiDAR-only
# checkpoint of sweeps/lidar_pretrain.yaml:
#   make sweep NAME=modules   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn modules trainer.init_from=PRETRAIN/0/checkpoints/last.pt
defaults:
  - config
  - override preset: bench
  - _self_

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
      fusion: concat,instances_only,contrastalign
