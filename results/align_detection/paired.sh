#!/bin/bash
# The paired comparisons of issue 31's detection targets (after run.sh): 1000 paired resamples.
#   bash results/align_detection/paired.sh concat
set -eu
cd /work/main
F=$1
R=/work/runs/det_$F
O=results/align_detection/$F
mkdir -p $O
cp $R/eval_none/metrics.json $O/none.json; cp $R/eval_none/per_sample.npz $O/none.per_sample.npz
cp $R/eval_edges/metrics.json $O/edges.json; cp $R/eval_edges/per_sample.npz $O/edges.per_sample.npz
P=".venv/bin/python tools/paired.py"
# align=edges against align=none, setting by setting
$P $O/none.json $O/edges.json --json $O/paired_edges_none.json
# its clean mAP without the stage against its noisy mAP with it
$P $O/none.json $O/edges.json --pair clean=spatial/graphbev_code --pair clean=temporal/camera_lag_s3 \
   --json $O/paired_kept.json
# lidar_only (clean; a camera error leaves it as it is) against the model with the stage
L=results/alignment_s100/lidar_only/metrics.json
$P $L $O/edges.json --pair clean=clean --pair clean=spatial/graphbev_code --pair clean=temporal/camera_lag_s3 \
   --json $O/paired_lidar_only.json
# another fusion with the stage against concat with the stage (after paired.sh concat)
if [ "$F" != concat ] && [ -f results/align_detection/concat/edges.json ]; then
  $P results/align_detection/concat/edges.json $O/edges.json --json $O/paired_concat_edges.json
fi
