#!/bin/bash
# The rest of session 2's tuning-seed runs, reordered so that no core idles: match statistics
# (clean and graphbev_code) of E0 and E1a now; once E2 has trained, its matches, E1a's oracle and
# the lidar_only stage 2 (the same recipe's reference).
cd /work/main
export CONTRASTALIGN_CACHE=/work/cache
M="trainer.threads=1 eval.noise=[clean,spatial:graphbev_code]"
.venv/bin/contrastalign-matches checkpoint=/work/runs/e0_s100_ca/checkpoints/last.pt $M out=/work/runs/e0_s100_ca/matches.json > /work/runs/e0_matches.log 2>&1 &
.venv/bin/contrastalign-matches checkpoint=/work/runs/e1a_s100_local/checkpoints/last.pt $M out=/work/runs/e1a_s100_local/matches.json > /work/runs/e1a_matches.log 2>&1 &
while [ ! -f /work/runs/e2_s100_local_hm/metrics.json ]; do sleep 20; done
.venv/bin/contrastalign-matches checkpoint=/work/runs/e2_s100_local_hm/checkpoints/last.pt $M out=/work/runs/e2_s100_local_hm/matches.json > /work/runs/e2_matches.log 2>&1 &
.venv/bin/contrastalign-eval checkpoint=/work/runs/e1a_s100_local/checkpoints/last.pt fusion.oracle=match $M out=/work/runs/e1a_s100_local/oracle_match.json > /work/runs/e1a_oracle.log 2>&1 &
PRE=/work/runs/s100_pre/0/checkpoints/last.pt
( /usr/bin/time -v .venv/bin/contrastalign-train preset=bench data.seed=100 data.num_val=600 'eval.noise=[clean,spatial:graphbev_code,temporal:3]' trainer.init_from=$PRE trainer.threads=1 trainer.progress=false fusion=lidar_only hydra.run.dir=/work/runs/e3_s100_lidar_only ) > /work/runs/e3_s100_lidar_only.log 2>&1 &
wait
echo done > /work/runs/e4.done
