# @package _global_
# The benchmark preset (docs/results.md): the demo model, trained longer on a larger cached
# synthetic dataset, evaluated on every misalignment setting of the paper's Tables 1-2.
# One training <= 15 min on 2 cores; the robustness sweep (4 fusions) ~2 h.
defaults:
  - demo
  - _self_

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
