#!/bin/bash
# Issue 32: the reported seed (data.seed=0, seed=0): stage 1, then the robustness sweep's
# lidar_only and concat jobs (1 thread each, side by side), with per-sample records; the
# copies in results/ are jobs 0 and 1 of rob_s0_a and, as 2, job 0 of rob_s0_b.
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
# then the sweep's contrastalign job, alone, when a core came free (its job 2 here)
/usr/bin/time -f "robustness_s0_ca wall=%e" .venv/bin/contrastalign-train -cd sweeps -cn robustness \
   trainer.init_from=/work/runs/s0_pre/0/checkpoints/last.pt fusion=contrastalign \
   trainer.threads=1 trainer.progress=false hydra.sweep.dir=/work/runs/rob_s0_b > /work/runs/rob_s0_b.log 2>&1
