# The robustness sweep repeated over seeds, for error bars (seed 0 is robustness.yaml itself).
# `seed` sets the model initialisation, the augmentation and the data order; the synthetic
# world (data.seed) stays fixed so every run sees the same train/val data.
#   contrastalign-train -cd sweeps -cn seeds
defaults:
  - config
  - override preset: bench
  - _self_

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      fusion: lidar_only,concat,graphbev,contrastalign
      seed: 1,2
