# @package _global_
# The recomposed ContrastAlign (fusion=contrastalign_local) trained under misalignment, then also
# evaluated with the sensor-level alignment stage.
defaults:
  - override /fusion: contrastalign_local
  - override /augment: misaligned

eval:
  align_also: [edges]
