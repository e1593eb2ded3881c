# The paper's Tables 1-2 question: does contrastive alignment make fusion robust?
# Four fusions trained on clean data (bench preset), each evaluated on clean, spatial dong2023
# s1-s5 and graphbev_code, temporal s1-s5 (camera lag) and temporal s3 with LiDAR lag.
# Stage 2 of BEVFusion's recipe: every model of the sweep starts from the stage-1 LiDAR-only
# checkpoint of sweeps/lidar_pretrain.yaml (lidar_only too, so every fusion gets the same
# LiDAR training):
#   make sweep NAME=robustness   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn robustness trainer.init_from=PRETRAIN/0/checkpoints/last.pt
defaults:
  - config
  - override preset: bench
  - _self_

trainer:
  init_from: LIDAR_PRETRAIN_CHECKPOINT  # a placeholder: the run stops and asks for the path

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      fusion: lidar_only,concat,graphbev,contrastalign
