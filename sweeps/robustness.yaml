# The paper's Tables 1-2 question: does contrastive alignment make fusion robust?
#   contrastalign-train -cd sweeps -cn robustness            (or: make sweep NAME=robustness)
# Four fusions trained on clean data (bench preset), each evaluated on clean, spatial dong2023
# s1-s5 and graphbev_code, temporal s1-s5 (camera lag) and temporal s3 with LiDAR lag.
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
