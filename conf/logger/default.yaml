# TensorBoard events (tb/) and a rerun recording (recording.rrd) per run.
defaults:
  - default_schema
  - _self_
