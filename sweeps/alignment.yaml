# Instance alignment against sensor alignment (docs/results.md, "Instance alignment"): four models
# from one stage 1, each evaluated clean, under graphbev_code and under a 0.3 s camera lag, on 600
# val samples (paired intervals need them; the first 120 are the other sweeps' val set):
#   alignment_job=lidar_only                      the LiDAR-only reference
#   alignment_job=concat_misaligned               concat with augment=misaligned
#   alignment_job=contrastalign_local_misaligned  contrastalign_local with augment=misaligned
#   alignment_job=contrastalign                   the paper's ContrastAlign, trained clean
# (sweeps/alignment_job/). The three fused models are evaluated a second time with align=edges
# (eval.align_also: metrics.align_edges.json and its per-sample tables beside metrics.json).
# Stage 2 of BEVFusion's recipe, from the stage-1 checkpoint of sweeps/lidar_pretrain.yaml:
#   make sweep NAME=alignment ARGS='hydra/launcher=joblib hydra.launcher.n_jobs=2'   (both stages), or by hand:
#   contrastalign-train -cd sweeps -cn alignment trainer.init_from=PRETRAIN/0/checkpoints/last.pt
# Then the instance fusions' retrieval matches (contrastalign-matches reads them from a checkpoint;
# a training job does not compute them), each also with the alignment stage:
#   for j in multirun/alignment/{2,3}; do
#     contrastalign-matches checkpoint=$j/checkpoints/last.pt trainer.threads=1 out=$j/matches.json
#     contrastalign-matches checkpoint=$j/checkpoints/last.pt align=edges trainer.threads=1 out=$j/matches.align_edges.json
#   done
# and the paired intervals against lidar_only and against concat trained the same way (the rows
# labelled `align=edges alignment_job=...` are the second evaluations):
#   contrastalign-report multirun/alignment --reference alignment_job=lidar_only --reference alignment_job=concat_misaligned
# Another data seed: stage 1 must see the same world, e.g.
#   make sweep NAME=alignment PRETRAIN_DIR=multirun/s100_pretrain SWEEP_DIR=multirun/s100_alignment \
#     PRETRAIN_ARGS=data.seed=100 ARGS=data.seed=100
defaults:
  - config
  - alignment_job: lidar_only
  - override preset: bench
  - _self_

data:
  num_val: 600
eval:
  noise: [clean, "spatial:graphbev_code", "temporal:3"]

trainer:
  init_from: LIDAR_PRETRAIN_CHECKPOINT  # a placeholder: the run stops and asks for the path

hydra:
  mode: MULTIRUN
  searchpath:
    - pkg://contrastalign.conf
  sweeper:
    params:
      alignment_job: lidar_only,concat_misaligned,contrastalign_local_misaligned,contrastalign
