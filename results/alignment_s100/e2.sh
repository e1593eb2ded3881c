#!/bin/bash
# Session 2 on the tuning seed (data.seed=100, 600 val): E1b = concat trained the same way (resumed
# from its step-300 checkpoint), E2 = attempt 2, ContrastAlign-local with the proposal heads' class
# heatmaps in the RoI features and loss_weight 1.0, same recipe. Then match statistics.
cd /work/main
export CONTRASTALIGN_CACHE=/work/cache
PRE=/work/runs/s100_pre/0/checkpoints/last.pt
COMMON="preset=bench data.seed=100 data.num_val=600 eval.noise=[clean,spatial:graphbev_code,temporal:3] trainer.init_from=$PRE trainer.threads=1 trainer.progress=false"
SAME="data.augment.misalign_prob=0.5 data.augment.misalign_mode=graphbev_code data.augment.lag_prob=0.25 data.augment.lag_max_s=0.5 fusion.camera_dropout=0.2"
( /usr/bin/time -v .venv/bin/contrastalign-train $COMMON fusion=concat $SAME trainer.resume=auto hydra.run.dir=/work/runs/e1b_s100_concat_same ) > /work/runs/e1b_s100_concat_same.log 2>&1 &
( /usr/bin/time -v .venv/bin/contrastalign-train $COMMON fusion=contrastalign_local $SAME fusion.heatmap_features=true fusion.loss_weight=1.0 hydra.run.dir=/work/runs/e2_s100_local_hm ) > /work/runs/e2_s100_local_hm.log 2>&1 &
wait
M="trainer.threads=1 eval.noise=[clean,spatial:graphbev_code,temporal:3]"
.venv/bin/contrastalign-matches checkpoint=/work/runs/e0_s100_ca/checkpoints/last.pt $M out=/work/runs/e0_s100_ca/matches.json > /work/runs/e0_matches.log 2>&1 &
.venv/bin/contrastalign-matches checkpoint=/work/runs/e1a_s100_local/checkpoints/last.pt $M out=/work/runs/e1a_s100_local/matches.json > /work/runs/e1a_matches.log 2>&1 &
wait
.venv/bin/contrastalign-matches checkpoint=/work/runs/e2_s100_local_hm/checkpoints/last.pt $M out=/work/runs/e2_s100_local_hm/matches.json > /work/runs/e2_matches.log 2>&1 &
.venv/bin/contrastalign-eval checkpoint=/work/runs/e1a_s100_local/checkpoints/last.pt fusion.oracle=match $M out=/work/runs/e1a_s100_local/oracle_match.json > /work/runs/e1a_oracle.log 2>&1 &
wait
echo done > /work/runs/e2.done
