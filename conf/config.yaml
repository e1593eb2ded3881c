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
  # Sensor-level alignment, the detector's first stage: none | edges (models/align/).
  - align: none
  - noise: clean
  - trainer: default
  - logger: default
  # Sizes across groups: preset=demo (CPU, minutes), preset=bench (the benchmark runs),
  # preset=nuscenes (the paper's sizes). Option-specific parts live in preset/<group>/.
  - preset: demo
  - optional preset/data: ${preset}_${data}
  - optional preset/head: ${preset}_${head}
  - optional preset/fusion: ${preset}_${fusion}
  # The training recipe: none | misaligned (training-time misalignment, conf/augment/). After the
  # presets, so that its values win over theirs and the groups' (the command line wins over all).
  - augment: none
  - optional augment/fusion: ${augment}_${fusion}
  # What the run prints also goes to <run dir>/train.log (contrastalign/logs.py).
  - override hydra/job_logging: contrastalign
  - _self_

# The top-level knobs tau, k and temperature (ContrastAlign's; config/schema.py), seed and device
# keep their schema defaults; a fusion that ignores a knob warns when it is set.

hydra:
  run:
    dir: outputs/${ca_run_id:}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: ${ca_output_subdir:}
  job:
    chdir: false
