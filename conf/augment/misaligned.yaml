# @package _global_
# The training-time misalignment recipe ("trained the same way" in docs/results.md): half the
# samples get graphbev_code's calibration noise scaled per sample (data/misalign.py:RandomMisalign),
# a quarter camera images up to 0.5 s old, and, for the fusions that have a camera BEV to drop,
# camera-BEV dropout 0.2 (augment/fusion/misaligned_<fusion>.yaml; lidar_only and camera_only
# have none). Values from the tuning seed (results/tuning-log.md, "The training-time levers, on
# the tuning seed"; "Instance alignment on the tuning seed"). Any fusion
# takes it; command-line overrides still win: augment=misaligned fusion.camera_dropout=0.1.
data:
  augment:
    misalign_prob: 0.5
    misalign_mode: graphbev_code
    lag_prob: 0.25
    lag_max_s: 0.5
