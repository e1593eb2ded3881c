#!/bin/bash
# Tuning seed (data.seed=100), 600 val samples: E0 = the paper-as-written ContrastAlign, clean training;
# E1a = ContrastAlign-local trained with misalignment (graphbev_code-scaled, p=0.5), camera lag (p=0.25, <=0.5 s)
# and camera-BEV dropout 0.2; E1b = concat trained the same way. Two at a time, 1 thread each.
cd /work/main
export CONTRASTALIGN_CACHE=/work/cache
PRE=/work/runs/s100_pre/0/checkpoints/last.pt
COMMON="preset=bench data.seed=100 data.num_val=600 eval.noise=[clean,spatial:graphbev_code,temporal:3] trainer.init_from=$PRE trainer.threads=1 trainer.progress=false"
SAME="data.augment.misalign_prob=0.5 data.augment.misalign_mode=graphbev_code data.augment.lag_prob=0.25 data.augment.lag_max_s=0.5 fusion.camera_dropout=0.2"
.venv/bin/contrastalign-train $COMMON fusion=contrastalign hydra.run.dir=/work/runs/e0_s100_ca > /work/runs/e0_s100_ca.log 2>&1 &
.venv/bin/contrastalign-train $COMMON fusion=contrastalign_local $SAME hydra.run.dir=/work/runs/e1a_s100_local > /work/runs/e1a_s100_local.log 2>&1 &
wait
.venv/bin/contrastalign-train $COMMON fusion=concat $SAME hydra.run.dir=/work/runs/e1b_s100_concat_same > /work/runs/e1b_s100_concat_same.log 2>&1 &
.venv/bin/contrastalign-eval checkpoint=/work/runs/e0_s100_ca/checkpoints/last.pt fusion.oracle=match 'eval.noise=[clean,"spatial:graphbev_code","temporal:3"]' trainer.threads=1 out=/work/runs/e0_s100_ca/oracle_match.json > /work/runs/e0_oracle.log 2>&1
.venv/bin/contrastalign-matches checkpoint=/work/runs/e0_s100_ca/checkpoints/last.pt trainer.threads=1 out=/work/runs/e0_s100_ca/matches.json > /work/runs/e0_matches.log 2>&1
wait
