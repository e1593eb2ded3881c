# @package _global_
# BEVFusion's concat trained the same way as ContrastAlign-local (augment=misaligned), then also
# evaluated with the sensor-level alignment stage.
defaults:
  - override /fusion: concat
  - override /augment: misaligned

eval:
  align_also: [edges]
