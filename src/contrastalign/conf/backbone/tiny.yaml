# A small ResNet-style CNN + GeneralizedLSSFPN: the CPU default (not from a paper).
defaults:
  - tiny_schema
  - _self_

_target_: contrastalign.models.camera.encoder.ImageEncoder
arch: tiny
widths: [16, 32, 64, 128]  # stem, then stages at strides 4, 8, 16
blocks: [1, 1, 1]
out_channels: 64
stride: 8
pretrained: null
strict: true
