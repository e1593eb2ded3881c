# The robustness sweep repeated over seeds, for error bars (seed 0 is robustness.yaml itself).
# `seed` sets the model initialisation, the augmentation and the data order; the synthetic
# world (data.seed) stays fixed so every run sees the same train/val data.
# Stage 2 of BEVFusion's recipe: every model of the sweep starts from the stage-1 LiDAR-only
# checkpoint of sweeps/lidar_pretrain.yaml (lidar_only too, so every fusion gets the same
# LiDAR training):
#   make sweep NAME=seeds   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn seeds trainer.init_from=PRETRAIN/0/checkpoints/last.pt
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
      seed: 1,2
