#!/bin/bash
# The reference of issue 31's detection targets: lidar_only, stage 2 from the same pretrain, its
# final evaluation on the 600 val samples, clean only (it reads no camera, so a camera error or
# lag leaves it as it is).
cd /work/main
export CONTRASTALIGN_CACHE=/work/cache OMP_NUM_THREADS=1
/usr/bin/time -f "train_lidar_only wall=%e" .venv/bin/contrastalign-train preset=bench data.seed=100 fusion=lidar_only \
  trainer.init_from=/work/runs/s100_pre/0/checkpoints/last.pt 'eval.noise=[clean]' data.num_val=600 trainer.threads=1 \
  trainer.progress=false trainer.resume=auto hydra.run.dir=/work/runs/det_lidar_only > /work/runs/det_lidar_only.train.log 2>&1
