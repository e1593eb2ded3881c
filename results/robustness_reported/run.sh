#!/bin/bash
# Issue 32: the reported seed (data.seed=0, seed=0): stage 1, then the robustness sweep's
# lidar_only and concat jobs (1 thread each, side by side), with per-sample records.
set -u
cd "$(dirname "$0")/../.."
export CONTRASTALIGN_CACHE=/work/cache OMP_NUM_THREADS=1
if [ ! -f /work/runs/s0_pre/0/metrics.json ]; then
/usr/bin/time -f "stage1_s0 wall=%e" .venv/bin/contrastalign-train -cd sweeps -cn lidar_pretrain trainer.threads=1 trainer.progress=false \
   hydra.sweep.dir=/work/runs/s0_pre > /work/runs/s0_pre.log 2>&1
fi
/usr/bin/time -f "robustness_s0_a wall=%e" .venv/bin/contrastalign-train -cd sweeps -cn robustness \
   trainer.init_from=/work/runs/s0_pre/0/checkpoints/last.pt fusion=lidar_only,concat \
   hydra/launcher=joblib hydra.launcher.n_jobs=2 trainer.threads=1 trainer.progress=false \
   hydra.sweep.dir=/work/runs/rob_s0_a > /work/runs/rob_s0_a.log 2>&1
