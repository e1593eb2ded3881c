# @package _global_
# The paper's ContrastAlign as written, trained clean (the paper's recipe), then also evaluated
# with the sensor-level alignment stage.
defaults:
  - override /fusion: contrastalign

eval:
  align_also: [edges]
