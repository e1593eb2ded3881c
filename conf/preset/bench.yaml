# @package _global_
# The benchmark preset (docs/results.md): the demo model, trained longer on a larger cached
# synthetic dataset, evaluated on every misalignment setting of the paper's Tables 1-2.
# One training <= 15 min on 2 cores; the robustness sweep (4 fusions) ~2 h.
defaults:
  - demo
  - _self_

# The world is made harder for the LiDAR and class-balanced, so that the camera can matter
# (issue 7; tuned on data.seed=100, results/tuning-log.md "Tuning"): 16 beams instead of the
# HDL-32E's 32, distant dark surfaces fading sooner, and every class equally frequent (the
# paper resamples nuScenes with CBGS, class-balanced grouping and sampling, to the same end).
data:
  world:
    lidar_beams: 16
    lidar_range_dropout: 0.6
    class_frequency_power: 0.0
trainer:
  max_steps: 900
  checkpoint_every: 300
eval:
  noise:
    - clean
    - "spatial:dong2023:1"
    - "spatial:dong2023:2"
    - "spatial:dong2023:3"
    - "spatial:dong2023:4"
    - "spatial:dong2023:5"
    - "spatial:graphbev_code"
    - "temporal:1"
    - "temporal:2"
    - "temporal:3"
    - "temporal:4"
    - "temporal:5"
    - "temporal:3:lidar"
  max_samples: null
logger:
  rerun_frames: 4
  viz_every: 100
