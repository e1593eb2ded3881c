# The training loop (engine/trainer.py). Optimiser: the paper's AdamW + one-cycle, max lr 1e-3, wd 0.01.
defaults:
  - default_schema
  - _self_
