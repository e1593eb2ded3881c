#!/bin/bash
# Issue 31 detection: models trained clean (align=none, bench preset, data.seed=100, stage 2 from
# the data.seed=100 lidar_only pretrain), each evaluated on 600 val samples with align=none and
# align=edges under clean, graphbev_code and a camera lag of 0.3 s. One chain per fusion, 1 thread.
#   bash results/align_detection/run.sh concat      (then graphbev, contrastalign)
set -u
cd /work/main
export CONTRASTALIGN_CACHE=/work/cache OMP_NUM_THREADS=1
F=$1
PRE=/work/runs/s100_pre/0/checkpoints/last.pt
R=/work/runs/det_$F
NOISE='eval.noise=[clean,"spatial:graphbev_code","temporal:3"]'
while [ ! -f /work/runs/s100_pre/0/metrics.json ]; do sleep 30; done
sleep 20
if [ ! -f $R/checkpoints/last.pt ] || [ ! -f $R/metrics.json ]; then
  /usr/bin/time -f "train_$F wall=%e" .venv/bin/contrastalign-train preset=bench data.seed=100 fusion=$F \
    trainer.init_from=$PRE 'eval.noise=[clean]' eval.max_samples=8 trainer.threads=1 trainer.progress=false \
    trainer.resume=auto hydra.run.dir=$R > /work/runs/det_$F.train.log 2>&1
fi
# The two evaluations ran side by side (one process each) in the measured runs.
for A in none edges; do
  /usr/bin/time -f "eval_${F}_$A wall=%e" .venv/bin/contrastalign-eval checkpoint=$R/checkpoints/last.pt align=$A \
    data.num_val=600 eval.max_samples=null "$NOISE" trainer.threads=1 run_dir=$R/eval_$A > /work/runs/det_${F}_$A.log 2>&1
done
