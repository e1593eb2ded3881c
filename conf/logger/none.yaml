# No TensorBoard, no rerun (metrics.json and checkpoints are still written).
defaults:
  - none_schema
  - _self_
tensorboard: false
rerun: false
