# contrastalign: the primary config. Every group option is typed by a dataclass in
# contrastalign/config/ (see schema.py); unknown keys and wrong types fail at composition.
defaults:
  - config_schema
  - data: synthetic
  - noise: clean
  - _self_

# ContrastAlign knobs (the fusion configs interpolate them; a fusion that ignores one warns).
tau: 0.1          # Eq. 7, BEV IoU threshold for positives; Table 7's best
k: 8              # Eq. 9, K nearest camera instances; Table 8's best
temperature: 0.1  # InfoNCE temperature
seed: 0
device: auto
