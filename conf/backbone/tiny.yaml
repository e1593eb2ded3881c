# A small ResNet-style CNN + GeneralizedLSSFPN: the CPU default (not from a paper).
defaults:
  - tiny_schema
  - _self_

arch: tiny
out_channels: 64
