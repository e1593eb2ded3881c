# contrastalign: the primary config. Every group option is typed by a dataclass in
# contrastalign/config/ (see schema.py); unknown keys and wrong types fail at composition.
defaults:
  - config_schema
  - data: synthetic
  - backbone: tiny
  - view_transform: depth_lss
  - lidar: pillars
  - fusion: concat
  - head: transfusion
  - noise: clean
  - trainer: default
  - logger: default
  # Sizes across groups: preset=demo (CPU, minutes), preset=bench (the benchmark runs),
  # preset=nuscenes (the paper's sizes). Option-specific parts live in preset/<group>/.
  - preset: demo
  - optional preset/data: ${preset}_${data}
  - optional preset/head: ${preset}_${head}
  - optional preset/fusion: ${preset}_${fusion}
  # What the run prints also goes to <run dir>/train.log (contrastalign/logs.py).
  - override hydra/job_logging: contrastalign
  - _self_

# ContrastAlign knobs (the fusion configs interpolate them; a fusion that ignores one warns).
tau: 0.1          # Eq. 7, BEV IoU threshold for positives; Table 7's best
k: 8              # Eq. 9, K nearest camera instances; Table 8's best
temperature: 0.1  # InfoNCE temperature
seed: 0
device: auto

hydra:
  run:
    dir: outputs/${ca_run_id:}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: ${ca_output_subdir:}
  job:
    chdir: false
