# Stage 1 of every bench sweep: the LiDAR-only model that the fused models start from
# (BEVFusion's recipe: the fused detector loads a trained LiDAR-only detector, then trains).
#   contrastalign-train -cd sweeps -cn lidar_pretrain hydra.sweep.dir=multirun/pretrain
# then pass its checkpoint to the stage-2 sweep:
#   contrastalign-train -cd sweeps -cn robustness trainer.init_from=multirun/pretrain/0/checkpoints/last.pt
# `make sweep NAME=robustness` runs both stages.
defaults:
  - config
  - override preset: bench
  - override fusion: lidar_only
  - _self_

eval:
  noise: [clean]

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      seed: "0"
